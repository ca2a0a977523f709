"""fsglove-retarget: the FSGlove SDK's retarget plugins (built on the public plugin API only)."""

__version__ = "0.1.0"
