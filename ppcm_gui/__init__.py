"""ppcm-gui: operator console for the push-pull multisection continuum manipulator (PPCM)."""

__version__ = "0.1.0"
