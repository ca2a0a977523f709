"""Shared simulator data for the exporter tests: real motion through the real hand stream."""

import pytest

from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand_stream import HandTracker

from fsglove_exporters.simdata import simulate_glove_frames


def hand_frames(recording, with_vertices=False):
    tracker = HandTracker(recording.profile, load_hand_model(recording.profile.hand), with_vertices=with_vertices)
    return [tracker.process(f) for f in recording.frames]

@pytest.fixture(scope="session")
def sim_right():
    return simulate_glove_frames("right", duration_s=1.0, seed=3)

@pytest.fixture(scope="session")
def sim_left():
    return simulate_glove_frames("left", duration_s=1.0, seed=4)

@pytest.fixture(scope="session")
def frames_right(sim_right):
    return hand_frames(sim_right)

@pytest.fixture(scope="session")
def frames_left(sim_left):
    return hand_frames(sim_left)
