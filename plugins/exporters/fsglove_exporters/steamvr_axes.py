"""SteamVR's own bone axes for the 31-bone OpenVR hand skeleton.

SteamVR's reference hand skeleton (the ``vr_glove`` skeleton SteamVR ships; the
facts below are read from Valve's ``handskeletonsimulation`` driver sample in the
openvr repository and the reference open-hand pose the OpenGloves driver carries)
gives every bone a right-handed frame of its own:

- finger and thumb bones (metacarpal to tip): x along the bone, the next bone's
  origin at ``(−length, 0, 0)`` for the right hand and ``(+length, 0, 0)`` for the
  left; a finger's z is its flexion axis (a curl is a positive rotation about +z
  on both hands: Valve's sample curls the intermediate and distal bones about z),
  its y points to the nail on the right hand and to the pad on the left; the
  thumb's z is the palm normal (out of the palm on the right hand, out of the
  back on the left), so its flexion across the palm turns about z too;
- the wrist: z toward the fingers, y toward the thumb, x out of the palm on the
  right hand and out of the back of the hand on the left;
- ``Aux_*`` bones: the distal bone's frame, in root space;
- Root: the space the wrist is given in (SteamVR: the controller's; here the
  project's world).

In the MANO model frame (right hand: fingers −x, back of the hand +y, thumb +z;
the left hand its x-mirror) the right hand's finger bones already have these
axes; the others differ by a fixed rotation per bone. ``steamvr_rest_axes`` gives
those rotations ``model_R_bone`` at rest, built from the calibrated skeleton's
own bone directions, so each bone's x runs exactly along it.
"""

from __future__ import annotations

import numpy as np

from fsglove_sdk.datamodel import HandSide

_PALM = np.array([0.0, -1.0, 0.0])
"""Palm normal (palmar), model frame, both hands (DESIGN §3: the back of the hand is +y)."""


def _orthonormal(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Columns ``x``, ``y`` made orthogonal to ``x``, ``x × y``: a rotation (``(3, 3)``)."""
    x = x / np.linalg.norm(x)
    y = y - (y @ x) * x
    y = y / np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def _from_x_and_z(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The rotation with columns ``x``, ``z × x``, ``z`` (``z`` made orthogonal to ``x``)."""
    xz = _orthonormal(x, z)  # columns x, z⊥, x × z⊥
    return np.stack([xz[:, 0], -xz[:, 2], xz[:, 1]], axis=1)


def steamvr_rest_axes(hand: HandSide | str, rest_bone_p: np.ndarray) -> np.ndarray:
    """``(31, 3, 3)`` ``model_R_bone``: each bone's SteamVR axes at rest, in the model frame.

    Args:
        hand: The hand the skeleton is of.
        rest_bone_p: ``(31, 3)`` where each bone starts at rest (SteamVR bone order), model frame, m.

    Returns:
        Rotations ``C`` with SteamVR's bone frame ``= world_R_bone @ C[bone]`` in every pose,
        for bone rotations that are the identity at rest (MANO's flat hand).
    """
    p = np.asarray(rest_bone_p, dtype=float)
    right = HandSide.parse(hand) is HandSide.RIGHT
    C = np.tile(np.eye(3), (31, 1, 1))
    chains = [list(range(2, 6))] + [list(range(b, b + 5)) for b in (6, 11, 16, 21)]
    for n, chain in enumerate(chains):
        for k, bone in enumerate(chain):
            # Toward the fingertip: to the next bone, or along the last segment for the tip bone.
            tipward = p[chain[k + 1]] - p[bone] if k + 1 < len(chain) else p[bone] - p[chain[k - 1]]
            x = -tipward if right else tipward  # right: the next bone at −x; left: at +x
            if n == 0:
                # The thumb's z is the palm normal (out of the palm on the right hand, out of the back on the left).
                C[bone] = _from_x_and_z(x, _PALM if right else -_PALM)
            else:
                # A finger's y points to the nail on the right hand, to the pad on the left: z is its flexion axis.
                C[bone] = _orthonormal(x, -_PALM if right else _PALM)
    # Wrist: z toward the middle finger's MCP, x out of the palm (right) or the back (left), y = z × x.
    fingers_palm = _orthonormal(p[12] - p[1], _PALM if right else -_PALM)
    C[1] = fingers_palm[:, [1, 2, 0]]
    C[26:31] = C[[4, 9, 14, 19, 24]]  # Aux_*: the distal bones
    return C
