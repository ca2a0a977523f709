"""Glove transport: the gRPC server on the SBC, the PC client source, and a source for the original server.

Modules: ``convert`` (glove frames ↔ ``fsglove.v1`` messages), ``clock`` (NTP
offset estimation), ``server`` (any ``Source`` → gRPC), ``client`` (control
calls), ``client_source`` (``grpc://`` source), ``v0_source`` (``fsglove-v0://``).
Nothing here imports torch or scipy.
"""
