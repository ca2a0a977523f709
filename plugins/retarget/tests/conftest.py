"""Shared fixtures of the retarget plugin tests: a subject, a simulated motion, pinch poses."""

from __future__ import annotations

import numpy as np
import pytest

from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.sim import MotionSpec, generate_motion

from fsglove_retarget.simulated import hand_frames


@pytest.fixture(autouse=True, scope="session")
def _robot_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    mp = pytest.MonkeyPatch()
    mp.setenv("FSGLOVE_CACHE", str(tmp_path_factory.mktemp("fsglove_cache")))
    yield
    mp.undo()


@pytest.fixture(scope="session")
def right_model():
    return load_hand_model("right")


@pytest.fixture(scope="session")
def subject_betas() -> np.ndarray:
    return np.random.default_rng(11).normal(0.0, 1.0, 10)


@pytest.fixture(scope="session")
def motion_frames(right_model, subject_betas):
    motion = generate_motion(MotionSpec(duration_s=3.0), np.random.default_rng(5))
    return hand_frames(right_model, subject_betas, motion.pose, motion.wrist_position, motion.times_ns)


@pytest.fixture(scope="session")
def pinch_poses(right_model, subject_betas) -> dict[str, np.ndarray]:
    from fsglove_sdk.sim.pinch import pinch_pose

    return {f: pinch_pose(right_model, subject_betas, f, np.random.default_rng(21 + k), max_iterations=40) for k, f in enumerate(("index", "middle", "ring"))}
