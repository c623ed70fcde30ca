"""Qt-free shared types every layer may import: config, resources, commands, snapshots, limits.

Nothing here imports another ppcm_gui package (the bottom layer of the contracts in
``pyproject.toml``).
"""
