"""fsglove-trackers: the FSGlove SDK's trackers plugins (built on the public plugin API only)."""

__version__ = "0.1.0"
