"""Qt-free console-side services: input mappings and modes, scripted runs, the worker bridge.

Runs in the console (GUI or headless) process, never in the control process.
"""
