"""fsglove-exporters: the FSGlove SDK's exporters plugins (built on the public plugin API only)."""

__version__ = "0.1.0"
