"""Qt-free console-side services: input hub, mappings and teleoperation modes, the camera and
capture services, the window's presenter and scripted runs.

Runs in the console (GUI or headless) process, never in the control process.
"""
