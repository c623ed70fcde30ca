"""Blade-by-blade survey: live blade counting, automatic capture, coverage (no Qt)."""
