"""The glove simulator: ground-truth hand motion, an HI229 measurement model, and a glove on ptys.

- ``motion``: anatomical joint-angle motion (smooth, grasp, flick, hold) and static poses.
- ``imu_model``: noise profiles, the true wearing (``A_i``, ``C_i``, biases) and IMU readings.
- ``glove``: ``SimulatedGlove``, HI229 frames on 16 pty pairs at real time, or into files.
- ``ground_truth``: the per-frame truth, keyed by host time.
- ``source``: ``SimulatedGloveSource``, the ``sim`` source read through the serial driver.
"""

from fsglove_sdk.sim.ground_truth import GroundTruth, GroundTruthFrame
from fsglove_sdk.sim.imu_model import PROFILES, ImuSimulator, NoiseProfile, SimulatedWearing, draw_wearing, get_profile
from fsglove_sdk.sim.motion import Motion, MotionSpec, generate_motion, join, static_pose

__all__ = [
    "PROFILES",
    "GroundTruth",
    "GroundTruthFrame",
    "ImuSimulator",
    "Motion",
    "MotionSpec",
    "NoiseProfile",
    "SimulatedWearing",
    "draw_wearing",
    "generate_motion",
    "get_profile",
    "join",
    "static_pose",
]
