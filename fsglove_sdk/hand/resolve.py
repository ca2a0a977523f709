"""Choose the hand model: the user's MANO file when given, else the open model.

Precedence: explicit file > explicit directory > ``$FSGLOVE_MANO_DIR`` > the
open model shipped with the SDK. A MANO location that was asked for but holds
no file for the hand is an error, never a silent fall back to the open model.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.model_data import KP_WRIST, TIP_GROUPS, HandModelData

MANO_DIR_ENV = "FSGLOVE_MANO_DIR"
SHAPE_RANGE_SIGMA = 2.0
"""``describe_model`` reports hand length at β[0] = ±this many standard deviations."""


def mano_file_name(hand: str | HandSide) -> str:
    """Official file name for a hand: ``MANO_RIGHT.pkl`` or ``MANO_LEFT.pkl``."""
    return f"MANO_{HandSide.parse(hand).value.upper()}.pkl"


def find_mano_file(
    hand: str | HandSide = "right", mano_path: str | Path | None = None, mano_dir: str | Path | None = None
) -> Path | None:
    """The MANO file to use, or ``None`` for the open model.

    Raises ``FileNotFoundError`` naming the path when a requested file or
    directory (argument or ``$FSGLOVE_MANO_DIR``) does not hold the hand's file.
    """
    if mano_path is not None:
        path = Path(mano_path).expanduser()
        if not path.is_file():
            raise FileNotFoundError(f"MANO file not found: {path}")
        return path
    source = "mano_dir"
    if mano_dir is None:
        mano_dir = os.environ.get(MANO_DIR_ENV) or None
        source = f"${MANO_DIR_ENV}"
    if mano_dir is None:
        return None
    path = Path(mano_dir).expanduser() / mano_file_name(hand)
    if not path.is_file():
        raise FileNotFoundError(f"{source} is {mano_dir} but {path} does not exist")
    return path


def load_hand_model(
    hand: str | HandSide = "right", mano_path: str | Path | None = None, mano_dir: str | Path | None = None
) -> HandModelData:
    """Load the hand model to use for ``hand`` (see the module docstring for the precedence)."""
    side = HandSide.parse(hand)
    path = find_mano_file(side, mano_path, mano_dir)
    if path is None:
        from fsglove_sdk.hand.open_model_io import load_open_model

        return load_open_model(side)
    from fsglove_sdk.hand.mano_loader import load_mano

    return load_mano(path, hand=side)


def rest_keypoint_span(data: HandModelData, betas: np.ndarray) -> float:
    """Wrist joint to middle fingertip vertex at zero pose for shape ``betas`` ``(S,)``, m.

    At zero pose linear blend skinning leaves the shaped template unchanged, so
    this needs no skinning: the wrist is ``J_regressor[0] @ v_shaped``.
    """
    v_shaped = data.v_template + data.shapedirs @ np.asarray(betas, dtype=float)
    wrist = data.J_regressor[KP_WRIST] @ v_shaped
    tip = v_shaped[int(data.vertex_groups[TIP_GROUPS[2]][0])]
    return float(np.linalg.norm(tip - wrist))


def describe_model(data: HandModelData) -> dict[str, Any]:
    """Plain summary for ``fsglove model info``: kind, source, sizes and shape range.

    ``hand_length_m`` maps ``"beta0=-2"``, ``"beta0=0"``, ``"beta0=+2"`` to the
    wrist→middle-tip length at zero pose, m.
    """
    betas = np.zeros(data.num_betas)
    lengths = {}
    for sigma in (-SHAPE_RANGE_SIGMA, 0.0, SHAPE_RANGE_SIGMA):
        betas[0] = sigma
        lengths[f"beta0={sigma:+g}" if sigma else "beta0=0"] = rest_keypoint_span(data, betas)
    return {
        "kind": "MANO" if data.name == "mano" else "open",
        "name": data.name,
        "hand": data.hand.value,
        "source": data.source,
        "vertices": data.num_vertices,
        "faces": int(data.faces.shape[0]),
        "joints": int(data.J_regressor.shape[0]),
        "betas": data.num_betas,
        "pose_correctives": data.posedirs is not None,
        "vertex_groups": sorted(data.vertex_groups),
        "hand_length_m": lengths,
    }
