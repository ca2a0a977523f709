"""fsglove-sdk: the open SDK for the FSGlove inertial data glove.

``import fsglove_sdk`` stays light (numpy only): the hand model, calibration and
plugins import torch, scipy and friends lazily where they are used.
"""

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, HandSide, ImuHealth, ImuSample, ImuStatus, RigidBodyPose
from fsglove_sdk.plugin_api import API_VERSION, Exporter, Retargeter, Source, Tracker

__version__ = "0.1.0"

__all__ = [
    "API_VERSION",
    "NUM_IMUS",
    "Exporter",
    "GloveFrame",
    "HandSide",
    "ImuHealth",
    "ImuSample",
    "ImuStatus",
    "Retargeter",
    "RigidBodyPose",
    "Source",
    "Tracker",
    "__version__",
]
