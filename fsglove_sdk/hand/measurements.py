"""Ruler measurements of a hand model: hand length and hand breadth, at rest pose.

Defined the way a person measures their own hand, palm flat and fingers together
and straight (the model's zero pose):

- **hand length**: straight-line distance from the distal wrist crease (the
  model's wrist joint) to the tip of the middle finger (its ``tip_middle`` vertex).
- **hand breadth**: caliper width across the heads of metacarpals 2–5, taken
  perpendicular to the hand's long axis (model z, the across-palm direction):
  from the most radial mesh point beside the index MCP to the most ulnar point
  beside the little MCP.

Both are linear in β up to the final norm, so ``MeasurementMap`` holds them as
``offset + basis @ β`` and evaluates on numpy arrays or torch tensors alike. The
breadth landmark vertices are chosen once on the mean shape (within
``BREADTH_SLAB_M`` of the MCP along the hand axis, on the wrist side of the knuckle
line, off the thumb), as a caliper would find them; the shape basis then moves them with β.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsglove_sdk.hand.model_data import FINGER_JOINTS, HandModelData

BREADTH_SLAB_M = 0.008
"""Half-width, along the hand axis, of the slab around each MCP searched for breadth landmarks, m."""

RULER_SIGMA_M = 0.002
"""Typical error of a hand length or breadth measured with a ruler by its owner (±2 mm), m."""


@dataclass(frozen=True)
class HandMeasurements:
    """Hand length and breadth as entered by the user (either may be missing), m.

    ``length_sigma_m`` / ``breadth_sigma_m``: how far off each value may be (1 σ), m.
    """

    length_m: float | None = None
    breadth_m: float | None = None
    length_sigma_m: float = RULER_SIGMA_M
    breadth_sigma_m: float = RULER_SIGMA_M

    def __post_init__(self) -> None:
        for name in ("length_m", "breadth_m"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and 0.02 < value < 0.5):
                raise ValueError(f"HandMeasurements.{name}: {value!r} is not a hand size in metres (0.02..0.5)")
        for name in ("length_sigma_m", "breadth_sigma_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"HandMeasurements.{name}: must be a positive distance in metres, got {value!r}")


@dataclass(frozen=True)
class MeasurementMap:
    """Length and breadth of a model as functions of β.

    Attributes:
        length_offset: ``(3,)`` wrist → middle tip vector at β = 0, m.
        length_basis: ``(3, S)`` its change per unit β, m.
        breadth_offset: scalar breadth at β = 0, m.
        breadth_basis: ``(S,)`` its change per unit β, m.
        breadth_vertices: ``(2,)`` the radial and ulnar landmark vertices.
    """

    length_offset: np.ndarray
    length_basis: np.ndarray
    breadth_offset: float
    breadth_basis: np.ndarray
    breadth_vertices: np.ndarray

    def length(self, betas):
        """Hand length for ``betas`` ``(..., S)`` (numpy or torch), m."""
        vec = _matvec(self.length_basis, betas) + _like(self.length_offset, betas)
        return (vec * vec).sum(-1) ** 0.5

    def breadth(self, betas):
        """Hand breadth for ``betas`` ``(..., S)`` (numpy or torch), m."""
        return self.breadth_offset + _matvec(self.breadth_basis[None, :], betas)[..., 0]


def _like(array: np.ndarray, betas):
    return array if isinstance(betas, np.ndarray) else betas.new_tensor(array)


def _matvec(basis: np.ndarray, betas):
    s = betas.shape[-1]
    if isinstance(betas, np.ndarray):
        return np.asarray(betas, dtype=float) @ basis[:, :s].T
    return betas @ betas.new_tensor(basis[:, :s]).T


def measurement_map(model: HandModelData) -> MeasurementMap:
    """Build the length / breadth maps of ``model`` (right or left)."""
    J = model.J_regressor
    sd = model.shapedirs
    tip = int(model.vertex_groups["tip_middle"][0])
    length_offset = model.v_template[tip] - J[0] @ model.v_template
    length_basis = sd[tip] - np.einsum("v,vcs->cs", J[0], sd)
    joints = J @ model.v_template
    index_mcp = joints[FINGER_JOINTS["index"][0]]
    little_mcp = joints[FINGER_JOINTS["little"][0]]
    across = np.sign(index_mcp[2] - little_mcp[2])
    wrist_x = joints[0, 0]
    verts = model.v_template
    thumb = list(FINGER_JOINTS["thumb"])
    # The thenar eminence reaches past the index knuckle; a caliper across the
    # knuckles does not touch it.
    not_thumb = model.weights[:, thumb].sum(axis=1) < 0.5

    def extreme(mcp: np.ndarray, direction: float) -> int:
        # Beside the knuckle along the hand axis, and on the wrist side of it: the
        # metacarpal head, not the web between the fingers.
        near = np.abs(verts[:, 0] - mcp[0]) < BREADTH_SLAB_M
        proximal = np.abs(verts[:, 0] - wrist_x) <= np.abs(mcp[0] - wrist_x) + BREADTH_SLAB_M
        cand = np.flatnonzero(near & proximal & not_thumb)
        if cand.size == 0:
            raise ValueError(f"{model.name}: no mesh vertices near the MCP joint at {mcp} to measure breadth")
        return int(cand[np.argmax(direction * verts[cand, 2])])

    radial = extreme(index_mcp, across)
    ulnar = extreme(little_mcp, -across)
    breadth_offset = float(across * (verts[radial, 2] - verts[ulnar, 2]))
    breadth_basis = across * (sd[radial, 2] - sd[ulnar, 2])
    return MeasurementMap(length_offset, length_basis, breadth_offset, breadth_basis, np.array([radial, ulnar]))


def measure_hand(model: HandModelData, betas: np.ndarray) -> HandMeasurements:
    """Length and breadth of ``model`` with shape ``betas`` ``(S,)``, as a ruler would read them."""
    mm = measurement_map(model)
    betas = np.asarray(betas, dtype=float)
    return HandMeasurements(float(mm.length(betas)), float(mm.breadth(betas)))
