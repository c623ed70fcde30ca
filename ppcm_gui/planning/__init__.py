"""Assisted insertion (no Qt): the engine model as the console sees it, row passability, a
collision-free path planner to a chosen view, and its execution through worker commands."""
