"""Contact sets of the calibration gestures, as data.

A contact names two vertex groups of the hand model that touch in a gesture.
Adding evidence (another pinch, an in-hand grasp) is a new entry here, not new
solver code; the groups must exist in the model (``HandModelData.vertex_groups``).
"""

from __future__ import annotations

from dataclasses import dataclass

from fsglove_sdk.hand.model_data import FINGERS, HandModelData


@dataclass(frozen=True)
class Contact:
    """Two vertex groups whose surfaces touch: ``group_a`` (thumb side) and ``group_b``."""

    group_a: str
    group_b: str


PINCH_FINGERS = ("index", "middle", "ring", "little")
"""Fingers of the four thumb-to-finger calibration pinches, in session order."""

PINCH_CONTACTS: dict[str, Contact] = {finger: Contact("pulp_thumb", f"pulp_{finger}") for finger in PINCH_FINGERS}
"""Thumb-to-<finger> pinch: the thumb pulp against that finger's pulp."""

TABLE_GROUPS: tuple[str, ...] = tuple(f"pulp_{finger}" for finger in FINGERS)
"""Fingertips flat on a table: these five pulp patches rest on one plane."""


def pinch_contact(finger: str) -> Contact:
    """The contact of the thumb-to-``finger`` pinch; ``ValueError`` naming the choices otherwise."""
    try:
        return PINCH_CONTACTS[finger]
    except KeyError:
        raise ValueError(f"no pinch contact for finger {finger!r}; expected one of {', '.join(PINCH_FINGERS)}") from None


def check_groups(model: HandModelData, groups: tuple[str, ...] | list[str]) -> None:
    """``ValueError`` naming the first group ``model`` lacks or holds empty."""
    for name in groups:
        idx = model.vertex_groups.get(name)
        if idx is None or len(idx) == 0:
            raise ValueError(f"hand model {model.name!r} has no vertex group {name!r} (needed for a contact)")
