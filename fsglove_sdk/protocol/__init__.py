"""Wire protocols spoken by the glove hardware (HI229 binary frames)."""

from fsglove_sdk.protocol.hi229 import (
    IMUSOL_FRAME_SIZE,
    MAX_PAYLOAD,
    Hi229Decoder,
    Hi229Record,
    encode_frame,
    encode_gwsol,
    encode_imusol,
    encode_items,
)

__all__ = [
    "IMUSOL_FRAME_SIZE",
    "MAX_PAYLOAD",
    "Hi229Decoder",
    "Hi229Record",
    "encode_frame",
    "encode_gwsol",
    "encode_imusol",
    "encode_items",
]
