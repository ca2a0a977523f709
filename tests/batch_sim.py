"""Simulated ``fsglove record`` files for the batch tests and benchmark.

Each recording holds both hands' raw glove frames (interleaved in time, as the recorder writes
them) and their calibration profiles as metadata, written by the real MCAP exporter. The profiles
carry the simulator's true wearing plus stated residual figures, so the QA table has something
to read back.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from fsglove_exporters.simdata import simulate_glove_frames

from fsglove_sdk.plugin_api import GROUP_EXPORTERS
from fsglove_sdk.registry import load

SIM_RESIDUALS = {"heading_spread_deg": 2.5, "hold_residual_deg": {"rest": [0.4] * 15 + [0.9], "x_rotation": [0.7] * 16},
                 "hinge_residual_deg": [1.1] * 15 + [3.2], "warnings": ["simulated"]}  # fmt: skip
"""Residuals stored with every simulated profile: the QA reads 2.5, 0.9, 3.2 and one warning."""


def write_sim_recording(path: Path, duration_s: float = 1.0, seed: int = 0, hands: tuple[str, ...] = ("right", "left"),
                        rate_hz: int = 100, chunk_size: int = 1 << 20) -> Path:  # fmt: skip
    """One simulated two-hand (or one-hand) recording at ``path`` (MCAP chunks of ``chunk_size`` bytes); returns ``path``."""
    sims = [simulate_glove_frames(h, duration_s=duration_s, rate_hz=rate_hz, seed=seed * 10 + k) for k, h in enumerate(hands)]
    profiles = [replace(s.profile, residuals=dict(SIM_RESIDUALS)) for s in sims]
    exporter = load(GROUP_EXPORTERS, "mcap")(str(path), {"profiles": profiles, "chunk_size": chunk_size})
    try:
        for frames in zip(*(s.frames for s in sims)):
            for frame in frames:
                exporter.write(frame)
    finally:
        exporter.close()
    return path
