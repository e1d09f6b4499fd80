"""sjrl: lifelong multi-agent path finding with rotations, checked against physics."""

__version__ = "0.1.0"
