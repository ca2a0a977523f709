"""Deterministic generator of the open MANO-format right-hand model (DESIGN §7).

The model is built from anthropometry only:

1. a rest skeleton (16 MANO joints plus 5 fingertip ends) from the DESIGN §7
   bone lengths, model frame of DESIGN §3 (fingers −x, back +y, thumb +z), m;
2. a closed surface: a smooth signed-distance union of tapered finger capsules,
   interdigital webs up to each crotch, a rounded palm slab, a thenar bulge and
   a forearm stub cut flat at the wrist, extracted as one manifold mesh by
   ``manifold3d``'s level set;
3. LBS weights from each vertex's position along its finger chain, with smooth
   blends across each joint (≤ 4 influences);
4. a non-negative joint regressor whose rows sum to 1, fitted on vertex rings;
5. a 10-D shape space: PCA of a sampled anthropometric population, each
   sample being the template deformed by per-bone affine maps blended with the
   LBS weights (same topology) and smoothed over the mesh, scaled so β ~ N(0, I).

``python -m fsglove_sdk.hand.open_model [--out PATH]`` regenerates the shipped
``fsglove_sdk/data/open_hand_right.npz``. Generation needs ``manifold3d`` and
``scipy`` (build time only; loading the shipped file needs neither).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.model_data import (
    FINGER_JOINTS,
    FINGERS,
    JOINT_PARENTS,
    NUM_JOINTS,
    HandModelData,
)

MODEL_NAME = "open-v1"
NUM_BETAS = 10
POPULATION_SIZE = 2000

WRIST_POSITION = np.array([0.095, 0.006, 0.006])
"""Rest wrist joint in the model frame, m (MANO-like: not at the origin)."""

# DESIGN §7 bone lengths, mm, mean and SD: (metacarpal, proximal, middle, distal).
# The thumb has no middle phalanx (nan).
_BONE_MEAN_MM = {
    "thumb": (46.2, 31.6, math.nan, 21.7),
    "index": (68.1, 39.8, 22.4, 15.8),
    "middle": (64.6, 44.6, 26.3, 17.4),
    "ring": (58.0, 41.4, 25.7, 17.3),
    "little": (53.7, 32.7, 18.1, 16.0),
}
_BONE_SD_MM = {
    "thumb": (3.9, 3.1, math.nan, 1.6),
    "index": (6.3, 4.9, 2.5, 2.3),
    "middle": (5.4, 3.8, 3.0, 1.9),
    "ring": (5.1, 3.9, 3.3, 2.2),
    "little": (4.4, 2.8, 2.5, 2.5),
}
_PULP_MM = 4.0
"""Soft tissue beyond the distal phalanx (DESIGN §7)."""

# Carpal span from the wrist joint to each metacarpal base, mm: sets wrist→MCP
# so that the β = 0 hand length (wrist to middle tip) sits between the male and
# female means of DESIGN §7.
_CARPAL_MM = {"index": 16.0, "middle": 21.0, "ring": 19.0, "little": 19.0}
# Lateral (z) MCP offsets from the wrist, mm: sets the breadth across MCPs 2-5.
_MCP_Z_MM = {"index": 26.0, "middle": 6.5, "ring": -12.0, "little": -28.5}
# Dorsal (y) MCP offsets, mm: the transverse metacarpal arch.
_MCP_Y_MM = {"index": 0.0, "middle": 1.5, "ring": 0.5, "little": -2.0}
# Rest splay of each finger in the palm plane, degrees toward +z (thumb side).
_SPLAY_DEG = {"index": 11.0, "middle": 1.5, "ring": -10.0, "little": -21.0}
# Finger radii, mm, at MCP, PIP, DIP and the fingertip sphere.
_RADII_MM = {
    "thumb": (12.5, 10.2, 9.2, 8.4),
    "index": (9.6, 8.5, 7.6, 7.0),
    "middle": (9.8, 8.7, 7.8, 7.2),
    "ring": (9.2, 8.2, 7.4, 6.8),
    "little": (8.2, 7.3, 6.6, 6.0),
}
_THUMB_CMC_MM = np.array([-31.0, -11.0, 21.0])
"""Thumb CMC offset from the wrist, mm (MANO: 39 mm wrist→CMC)."""
# Thumb bone directions: (angle from −x toward +z, palmar tilt toward −y), degrees.
_THUMB_DIRS_DEG = ((38.0, 16.0), (30.0, 10.0), (24.0, 6.0))
_FINGER_Y_SCALE = 0.88
"""Finger cross-sections are wider than tall."""


@dataclass(frozen=True)
class Skeleton:
    """Joint positions of one hand in the model frame, m.

    Attributes:
        joints: ``(16, 3)`` MANO joints.
        tips: ``(5, 3)`` fingertip ends (skin), ``FINGERS`` order.
        radii: ``(5, 4)`` finger radii at the chain's first joint, the two
            middle joints and the tip sphere, m.
    """

    joints: np.ndarray
    tips: np.ndarray
    radii: np.ndarray


@dataclass(frozen=True)
class Anthropometry:
    """Parameters of one hand: bone lengths and scale factors.

    Attributes:
        bones: ``(5, 4)`` bone lengths, mm, ``FINGERS`` order, (metacarpal,
            proximal, middle, distal + pulp); the thumb's middle entry is unused.
        size: Overall size factor (carpals, thumb base, palm).
        breadth: Palm breadth factor (lateral MCP offsets).
        thickness: Thickness factor (palm and finger radii).
    """

    bones: np.ndarray
    size: float = 1.0
    breadth: float = 1.0
    thickness: float = 1.0


def mean_anthropometry() -> Anthropometry:
    """The population mean (DESIGN §7 means, pulp added to the distal bones)."""
    bones = np.array([_BONE_MEAN_MM[f] for f in FINGERS], dtype=float)
    bones[:, 3] += _PULP_MM
    bones[0, 2] = 0.0
    return Anthropometry(bones=bones)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _finger_dir(finger: str) -> np.ndarray:
    a = math.radians(_SPLAY_DEG[finger])
    return np.array([-math.cos(a), 0.0, math.sin(a)])


def _thumb_dir(k: int) -> np.ndarray:
    az, tilt = (math.radians(x) for x in _THUMB_DIRS_DEG[k])
    return _unit(np.array([-math.cos(az) * math.cos(tilt), -math.sin(tilt), math.sin(az) * math.cos(tilt)]))


def build_skeleton(a: Anthropometry) -> Skeleton:
    """Skeleton of a hand with anthropometry ``a``; m, model frame."""
    joints = np.zeros((NUM_JOINTS, 3))
    tips = np.zeros((5, 3))
    radii = np.zeros((5, 4))
    joints[0] = WRIST_POSITION
    for i, finger in enumerate(FINGERS):
        bones = a.bones[i] * 1e-3
        radii[i] = np.array(_RADII_MM[finger]) * 1e-3 * a.thickness
        j1, j2, j3 = FINGER_JOINTS[finger]
        if finger == "thumb":
            cmc = _THUMB_CMC_MM * 1e-3 * np.array([a.size, a.thickness, a.size])
            joints[j1] = WRIST_POSITION + cmc
            joints[j2] = joints[j1] + bones[0] * _thumb_dir(0)
            joints[j3] = joints[j2] + bones[1] * _thumb_dir(1)
            tips[i] = joints[j3] + bones[3] * _thumb_dir(2)
            continue
        reach = _CARPAL_MM[finger] * 1e-3 * a.size + bones[0]
        z = _MCP_Z_MM[finger] * 1e-3 * a.breadth
        y = _MCP_Y_MM[finger] * 1e-3 * a.thickness
        joints[j1] = WRIST_POSITION + np.array([-math.sqrt(reach**2 - z**2), y, z])
        u = _finger_dir(finger)
        joints[j2] = joints[j1] + bones[1] * u
        joints[j3] = joints[j2] + bones[2] * u
        tips[i] = joints[j3] + bones[3] * u
    return Skeleton(joints=joints, tips=tips, radii=radii)


def _chain_points(skel: Skeleton, i: int) -> np.ndarray:
    """``(5, 3)`` wrist, the finger's three joints and its tip, m."""
    j1, j2, j3 = FINGER_JOINTS[FINGERS[i]]
    return np.stack([skel.joints[0], skel.joints[j1], skel.joints[j2], skel.joints[j3], skel.tips[i]])


# ---------------------------------------------------------------- surface


def _segment_sdf(p: np.ndarray, a: np.ndarray, b: np.ndarray, ra: float, rb: float, y_scale: float) -> np.ndarray:
    """Approximate SDF of a tapered capsule ``a→b`` (radii ``ra→rb``) at points ``(N, 3)``.

    The cross-section is squashed by ``y_scale`` along the model y axis (dorsal).
    """
    pa = p - a
    ba = b - a
    h = np.clip(pa @ ba / (ba @ ba), 0.0, 1.0)
    d = pa - h[:, None] * ba
    d[:, 1] /= y_scale
    # Scaling by y_scale (< 1) keeps the value a distance lower bound; the zero set is the ellipse.
    return (np.linalg.norm(d, axis=1) - (ra + (rb - ra) * h)) * min(1.0, y_scale)


def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum with blend radius ``k``."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def _polygon_sdf_2d(q: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Signed distance of points ``(N, 2)`` to a convex CCW polygon ``(K, 2)`` (negative inside)."""
    d = np.full(len(q), np.inf)
    inside = np.ones(len(q), dtype=bool)
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        e = b - a
        w = q - a
        h = np.clip(w @ e / (e @ e), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(w - h[:, None] * e, axis=1))
        inside &= (e[0] * w[:, 1] - e[1] * w[:, 0]) > 0.0
    return np.where(inside, -d, d)


def _finger_sdf(p: np.ndarray, skel: Skeleton, i: int) -> np.ndarray:
    pts = _chain_points(skel, i)
    r = skel.radii[i]
    tip_center = pts[4] - r[3] * _unit(pts[4] - pts[3])
    ys = 1.0 if i == 0 else _FINGER_Y_SCALE
    d = _segment_sdf(p, pts[1], pts[2], r[0], r[1], ys)
    d = np.minimum(d, _segment_sdf(p, pts[2], pts[3], r[1], r[2], ys))
    return np.minimum(d, _segment_sdf(p, pts[3], tip_center, r[2], r[3], ys))


def _rounded_slab_sdf(p: np.ndarray, poly: np.ndarray, y_mid: float, half: float, rnd: float) -> np.ndarray:
    """Slab over a convex CCW ``(x, z)`` polygon, ``half`` thick about ``y_mid``, rounded by ``rnd``, m."""
    d2 = _polygon_sdf_2d(p[:, [0, 2]], poly)
    dy = np.abs(p[:, 1] - y_mid) - half
    return np.hypot(np.maximum(d2, 0.0), np.maximum(dy, 0.0)) + np.minimum(np.maximum(d2, dy), 0.0) - rnd


def _ccw(poly: np.ndarray) -> np.ndarray:
    e0, e1 = poly[1] - poly[0], poly[2] - poly[1]
    return poly[::-1] if e0[0] * e1[1] - e0[1] * e1[0] < 0 else poly


# Interdigital webs: crotch distance beyond the MCPs along the finger, mm, and
# the web's rounding radius (its half thickness), mm.
_WEB_CROTCH_MM = {("index", "middle"): 22.0, ("middle", "ring"): 20.0, ("ring", "little"): 17.0}
_WEB_ROUND_MM = 5.0


def _web_sdf(p: np.ndarray, skel: Skeleton) -> np.ndarray:
    """Webs filling the wedge between adjacent fingers 2-5 up to the crotch.

    Above the crotch the finger gap is wide enough for the level set to resolve;
    below it, the nearly parallel finger sides would leave a slit thinner than
    the extraction grid.
    """
    rnd = _WEB_ROUND_MM * 1e-3
    d = np.full(len(p), np.inf)
    for (fa, fb), crotch in _WEB_CROTCH_MM.items():
        ends = []
        for f in (fa, fb):
            pts = _chain_points(skel, FINGERS.index(f))
            u = _unit(pts[2] - pts[1])
            ends.append((pts[1], pts[1] + (crotch * 1e-3 - rnd) * u))
        (a0, a1), (b0, b1) = ends
        poly = _ccw(np.array([a0, a1, b1, b0])[:, [0, 2]])
        y_mid = float(np.mean([a0[1], a1[1], b0[1], b1[1]]))
        d = np.minimum(d, _rounded_slab_sdf(p, poly, y_mid, 0.0, rnd))
    return d


def _palm_sdf(p: np.ndarray, skel: Skeleton) -> np.ndarray:
    """Rounded palm slab between the wrist and the MCP row, with a forearm stub."""
    w = skel.joints[0]
    mcp = skel.joints[[1, 4, 10, 7]]
    rnd = 0.0095
    # Polygon in (x, z); reorder it counter-clockwise for the inside test.
    poly = np.array(
        [
            [w[0] + 0.004, w[2] - 0.020],
            [w[0] + 0.004, w[2] + 0.016],
            [mcp[0, 0] + 0.006, mcp[0, 2] + 0.002],
            [mcp[1, 0] + 0.003, mcp[1, 2]],
            [mcp[3, 0] + 0.004, mcp[3, 2] - 0.002],
        ]
    )
    poly = _ccw(poly)
    palm = _rounded_slab_sdf(p, poly, w[1] - 0.002, 0.0045, rnd)
    # Forearm stub: elliptic cylinder along x, cut flat at the wrist cap.
    q = p - w
    arm = np.hypot(q[:, 1] / 0.0185, q[:, 2] / 0.029) * 0.0185 - 0.0185
    arm = np.maximum(arm, -q[:, 0] - 0.01)
    return _smin(palm, arm, 0.012)


def _thenar_sdf(p: np.ndarray, skel: Skeleton) -> np.ndarray:
    """Ellipsoidal thenar eminence over the thumb metacarpal, palmar side."""
    cmc, mcp = skel.joints[13], skel.joints[14]
    c = 0.55 * cmc + 0.45 * mcp + np.array([0.006, -0.005, -0.010])
    axes = np.array([0.026, 0.012, 0.017])
    q = (p - c) / axes
    return (np.linalg.norm(q, axis=1) - 1.0) * axes.min()


_WEB_BLEND = 0.003
"""Fillet radius where a web meets the finger sides, m."""

CAP_OFFSET = 0.024
"""The forearm stub is cut flat this far proximal (+x) of the wrist joint, m."""


def hand_sdf(p: np.ndarray, skel: Skeleton) -> np.ndarray:
    """Signed distance (negative inside), m, of the hand surface at points ``(N, 3)``."""
    palm = _smin(_palm_sdf(p, skel), _thenar_sdf(p, skel), 0.010)
    fingers = _finger_sdf(p, skel, 1)
    for i in (2, 3, 4):
        fingers = np.minimum(fingers, _finger_sdf(p, skel, i))
    fingers = _smin(fingers, _web_sdf(p, skel), _WEB_BLEND)
    d = _smin(palm, fingers, 0.006)
    d = _smin(d, _finger_sdf(p, skel, 0), 0.011)
    return np.maximum(d, p[:, 0] - (skel.joints[0, 0] + CAP_OFFSET))


def _extract_surface(skel: Skeleton, edge_length: float) -> tuple[np.ndarray, np.ndarray]:
    """Level-set the SDF into a manifold mesh; vertices and faces in a canonical order."""
    import manifold3d

    lo = np.minimum(skel.joints.min(0), skel.tips.min(0)) - 0.03
    hi = np.maximum(skel.joints.max(0), skel.tips.max(0)) + 0.03
    hi[0] = skel.joints[0, 0] + CAP_OFFSET + 0.005
    step = 0.0012
    axes = [np.arange(lo[k], hi[k] + step, step) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    values = -hand_sdf(grid, skel).reshape(len(axes[0]), len(axes[1]), len(axes[2]))
    origin = (float(lo[0]), float(lo[1]), float(lo[2]))
    shape = values.shape
    flat = values.ravel().tolist()
    nx, ny, nz = shape
    inv = 1.0 / step

    def field(x: float, y: float, z: float) -> float:
        # Trilinear interpolation of the sampled field (positive inside).
        fx, fy, fz = (x - origin[0]) * inv, (y - origin[1]) * inv, (z - origin[2]) * inv
        i, j, k = int(fx), int(fy), int(fz)
        if i < 0 or j < 0 or k < 0 or i >= nx - 1 or j >= ny - 1 or k >= nz - 1:
            return -1.0
        tx, ty, tz = fx - i, fy - j, fz - k
        b = (i * ny + j) * nz + k
        c000, c001 = flat[b], flat[b + 1]
        c010, c011 = flat[b + nz], flat[b + nz + 1]
        b1 = b + ny * nz
        c100, c101 = flat[b1], flat[b1 + 1]
        c110, c111 = flat[b1 + nz], flat[b1 + nz + 1]
        c00 = c000 + (c001 - c000) * tz
        c01 = c010 + (c011 - c010) * tz
        c10 = c100 + (c101 - c100) * tz
        c11 = c110 + (c111 - c110) * tz
        c0 = c00 + (c01 - c00) * ty
        c1 = c10 + (c11 - c10) * ty
        return c0 + (c1 - c0) * tx

    bounds = [*(lo + step), *(hi - 2 * step)]
    mesh = manifold3d.Manifold.level_set(field, bounds, edge_length).to_mesh64()
    verts = np.asarray(mesh.vert_properties, dtype=float)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    return _canonical_mesh(verts, faces)


def _canonical_mesh(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sort vertices (lexicographic, rounded to 1 nm) and faces so the output is order-independent."""
    key = np.round(verts * 1e9).astype(np.int64)
    order = np.lexsort((key[:, 2], key[:, 1], key[:, 0]))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    faces = rank[faces]
    # Rotate each triangle so its smallest index comes first (winding kept), then sort rows.
    shift = np.argmin(faces, axis=1)
    idx = (np.arange(3)[None, :] + shift[:, None]) % 3
    faces = np.take_along_axis(faces, idx, axis=1)
    faces = faces[np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))]
    return verts[order], faces


# ---------------------------------------------------------------- skinning

_CHAIN_LINKS = {
    "thumb": (0, 13, 14, 15),
    "index": (0, 1, 2, 3),
    "middle": (0, 4, 5, 6),
    "ring": (0, 10, 11, 12),
    "little": (0, 7, 8, 9),
}
"""Link skinned along each segment of a chain (wrist→j1, j1→j2, j2→j3, j3→tip)."""

_BLEND_HALF_WIDTH = {"thumb": (0.014, 0.008, 0.007), "index": (0.008, 0.006, 0.005)}
"""Half-width of the weight blend across each chain joint, m (fingers share the index row)."""
_CHAIN_TAU = 0.0008
"""Softness of the vertex-to-chain assignment on the capsule distance, m."""


def _project_on_polyline(p: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc-length parameter ``(N,)`` of each point's nearest polyline point, and the knot arc lengths."""
    seg = np.diff(pts, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    knots = np.concatenate([[0.0], np.cumsum(lengths)])
    best = np.full(len(p), np.inf)
    s = np.zeros(len(p))
    for k in range(len(seg)):
        h = np.clip((p - pts[k]) @ seg[k] / lengths[k] ** 2, 0.0, 1.0)
        d = np.linalg.norm(p - pts[k] - h[:, None] * seg[k], axis=1)
        closer = d < best
        best = np.where(closer, d, best)
        s = np.where(closer, knots[k] + h * lengths[k], s)
    # Past the last knot, keep extrapolating so tip vertices stay on the last link.
    return s, knots


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def skinning_weights(verts: np.ndarray, skel: Skeleton, max_influences: int = 4) -> np.ndarray:
    """``(V, 16)`` LBS weights: blends along each chain, chains mixed by capsule distance."""
    chain_w = np.zeros((5, len(verts), NUM_JOINTS))
    chain_d = np.zeros((5, len(verts)))
    for i, finger in enumerate(FINGERS):
        pts = _chain_points(skel, i)
        s, knots = _project_on_polyline(verts, pts)
        hw = _BLEND_HALF_WIDTH.get(finger, _BLEND_HALF_WIDTH["index"])
        steps = [_smoothstep((s - knots[k + 1] + hw[k]) / (2.0 * hw[k])) for k in range(3)]
        links = _CHAIN_LINKS[finger]
        bounds = [np.ones(len(verts))] + steps + [np.zeros(len(verts))]
        for k, link in enumerate(links):
            chain_w[i, :, link] += bounds[k] - bounds[k + 1]
        chain_d[i] = np.maximum(_finger_sdf(verts, skel, i), 0.0)
    logits = -(chain_d - chain_d.min(0)) / _CHAIN_TAU
    member = np.exp(logits)
    member /= member.sum(0)
    w = np.einsum("cv,cvj->vj", member, chain_w)
    return _prune_weights(w, max_influences)


def _prune_weights(w: np.ndarray, k: int, floor: float = 1e-3) -> np.ndarray:
    """Keep the ``k`` largest weights per row (ties broken by joint index), drop tiny ones, renormalise."""
    order = np.argsort(-w, axis=1, kind="stable")
    keep = np.zeros_like(w, dtype=bool)
    np.put_along_axis(keep, order[:, :k], True, axis=1)
    w = np.where(keep & (w >= floor), w, 0.0)
    return w / w.sum(1, keepdims=True)


# ---------------------------------------------------------------- joint regressor


def joint_regressor(verts: np.ndarray, weights: np.ndarray, skel: Skeleton) -> np.ndarray:
    """``(16, V)`` non-negative regressor, rows sum to 1, reproducing the rest joints.

    Each joint is a convex combination of the vertex ring around it (vertices
    skinned to the joint's own or parent link, in a slab across the bone axis),
    fitted by NNLS toward a Gaussian prior over the ring.
    """
    from scipy.optimize import nnls

    reg = np.zeros((NUM_JOINTS, len(verts)))
    for j in range(NUM_JOINTS):
        c = skel.joints[j]
        if j == 0:
            axis = np.array([1.0, 0.0, 0.0])
            links = weights[:, 0]
            slab, radius = 0.006, 0.05
        else:
            finger = next(f for f, js in FINGER_JOINTS.items() if j in js)
            i = FINGERS.index(finger)
            pts = _chain_points(skel, i)
            k = FINGER_JOINTS[finger].index(j) + 1
            axis = _unit(pts[k + 1] - pts[k - 1])
            links = weights[:, j] + weights[:, JOINT_PARENTS[j]]
            slab, radius = 0.004, 2.2 * skel.radii[i][min(k - 1, 3)]
        rel = verts - c
        along = rel @ axis
        radial = np.linalg.norm(rel - along[:, None] * axis, axis=1)
        ring = np.flatnonzero((np.abs(along) < slab) & (radial < radius) & (links > 0.3))
        prior = np.exp(-0.5 * (along[ring] / (0.5 * slab)) ** 2)
        prior /= prior.sum()
        lam = 1e-3
        mu = 10.0
        A = np.vstack([verts[ring].T, mu * np.ones((1, len(ring))), lam * np.eye(len(ring))])
        b = np.concatenate([c, [mu], lam * prior])
        x, _ = nnls(A, b, maxiter=50 * len(ring))
        reg[j, ring] = x / x.sum()
    return reg


# ---------------------------------------------------------------- shape space

_SIZE_SD = 0.065
"""Shared size factor SD (bone lengths correlate strongly within a hand)."""
_FINGER_SHARE = 0.5
"""Fraction of the non-size bone variance shared by the bones of one finger."""
_BREADTH_SD = 0.035
_THICKNESS_SD = 0.06


def sample_population(n: int, seed: int = 0) -> list[Anthropometry]:
    """``n`` hands drawn around the DESIGN §7 means and SDs, with realistic correlations."""
    rng = np.random.default_rng(seed)
    mean = mean_anthropometry()
    sd = np.array([_BONE_SD_MM[f] for f in FINGERS], dtype=float)
    raw_mean = np.array([_BONE_MEAN_MM[f] for f in FINGERS], dtype=float)
    rel = np.nan_to_num(sd / raw_mean)
    res = np.sqrt(np.maximum(rel**2 - _SIZE_SD**2, 0.02**2))
    out = []
    for _ in range(n):
        g = 1.0 + _SIZE_SD * rng.standard_normal()
        per_finger = rng.standard_normal((5, 1))
        per_bone = rng.standard_normal((5, 4))
        eps = res * (math.sqrt(_FINGER_SHARE) * per_finger + math.sqrt(1.0 - _FINGER_SHARE) * per_bone)
        bones = mean.bones * g * (1.0 + eps)
        bones[0, 2] = 0.0
        out.append(
            Anthropometry(
                bones=bones,
                size=g,
                breadth=g * (1.0 + _BREADTH_SD * rng.standard_normal()),
                thickness=g * (1.0 + _THICKNESS_SD * rng.standard_normal()),
            )
        )
    return out


def _bone_affines(rest: Skeleton, new: Skeleton, a: Anthropometry) -> np.ndarray:
    """``(16, 3, 4)`` affine maps taking each rest link to the new hand's link."""
    T = np.zeros((NUM_JOINTS, 3, 4))
    w0, w1 = rest.joints[0], new.joints[0]
    reach = np.mean([(new.joints[j, 0] - w1[0]) / (rest.joints[j, 0] - w0[0]) for j in (1, 4, 7, 10)])
    A0 = _fit_palm_map(rest.joints[_PALM_JOINTS] - w0, new.joints[_PALM_JOINTS] - w1, np.diag([reach, a.thickness, a.breadth]))
    T[0, :, :3] = A0
    T[0, :, 3] = w1 - A0 @ w0
    for i, finger in enumerate(FINGERS):
        pr, pn = _chain_points(rest, i), _chain_points(new, i)
        for k, j in enumerate(FINGER_JOINTS[finger]):
            u = _unit(pr[k + 2] - pr[k + 1])
            un = _unit(pn[k + 2] - pn[k + 1])
            sl = np.linalg.norm(pn[k + 2] - pn[k + 1]) / np.linalg.norm(pr[k + 2] - pr[k + 1])
            R = _align(u, un)
            A = R @ (sl * np.outer(u, u) + a.thickness * (np.eye(3) - np.outer(u, u)))
            T[j, :, :3] = A
            T[j, :, 3] = pn[k + 1] - A @ pr[k + 1]
    return T


_PALM_JOINTS = [1, 4, 7, 10, 13]
"""Chain bases the wrist link's map should carry to the new hand (MCPs 2-5, thumb CMC)."""
_PALM_FIT_PRIOR = 2e-4
"""Pull of the wrist link's map toward the per-axis scaling, m² (the bases barely constrain y)."""


def _fit_palm_map(rest_rel: np.ndarray, new_rel: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """``(3, 3)`` linear map about the wrist taking ``rest_rel (K, 3)`` near ``new_rel``, ridge-pulled to ``prior``.

    Matching the chain bases keeps the palm and the finger links in agreement at
    each MCP, so the skin ring there (blended across both) lands on the new joint.
    """
    lhs = rest_rel.T @ rest_rel + _PALM_FIT_PRIOR * np.eye(3)
    rhs = new_rel.T @ rest_rel + _PALM_FIT_PRIOR * prior
    return np.linalg.solve(lhs, rhs.T).T


def _align(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit ``u`` to unit ``v``."""
    c = float(u @ v)
    w = np.cross(u, v)
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def deform_template(verts: np.ndarray, weights: np.ndarray, rest: Skeleton, a: Anthropometry) -> tuple[np.ndarray, Skeleton]:
    """Template ``(V, 3)`` reshaped to anthropometry ``a`` (same topology), and that hand's skeleton."""
    new = build_skeleton(a)
    T = _bone_affines(rest, new, a)
    blended = np.einsum("vj,jab->vab", weights, T)
    return np.einsum("vab,vb->va", blended[:, :, :3], verts) + blended[:, :, 3], new


_SMOOTH_ITERATIONS = 10
_SMOOTH_STEP = 0.5


def smooth_displacements(disp: np.ndarray, faces: np.ndarray, iterations: int = _SMOOTH_ITERATIONS) -> np.ndarray:
    """Umbrella-operator smoothing of per-vertex displacement fields ``(V, ...)`` over the mesh graph.

    The LBS-blended bone maps change quickly where two finger chains meet (the
    web crotches); smoothing the displacement (not the positions) spreads that
    change over a few rings so no face folds, while the near-affine field
    elsewhere is left almost unchanged.
    """
    from scipy.sparse import coo_matrix

    n = len(disp)
    i = faces[:, [0, 1, 2, 1, 2, 0]].ravel()
    j = faces[:, [1, 2, 0, 0, 1, 2]].ravel()
    adj = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
    adj.data[:] = 1.0  # each edge appears in two faces
    mean = adj.multiply(1.0 / np.asarray(adj.sum(1))).tocsr()
    flat = disp.reshape(n, -1)
    for _ in range(iterations):
        flat = (1.0 - _SMOOTH_STEP) * flat + _SMOOTH_STEP * (mean @ flat)
    return flat.reshape(disp.shape)


def shape_space(
    verts: np.ndarray, faces: np.ndarray, weights: np.ndarray, rest: Skeleton, n: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """``(V, 3, 10)`` shapedirs (m per unit β, β ~ N(0, I)) and the explained-variance ratios ``(10,)``.

    Each population sample's displacement is smoothed over the mesh before the PCA.
    """
    pop = sample_population(n, seed)
    # A sample's displacement is linear in its bone maps through the blend
    # features w_vj·[v, 1]; smoothing those once smooths every sample's displacement
    # (the constant −v term cancels in the centring below).
    features = weights[:, :, None] * np.concatenate([verts, np.ones((len(verts), 1))], axis=1)[:, None, :]
    features = smooth_displacements(features, faces).reshape(len(verts), -1)
    T = np.stack([_bone_affines(rest, build_skeleton(a), a) for a in pop])  # (n, 16, 3, 4)
    D = (T.transpose(0, 2, 1, 3).reshape(n * 3, -1) @ features.T).reshape(n, 3, len(verts)).transpose(0, 2, 1).reshape(n, -1)
    D -= D.mean(0)
    gram = D @ D.T
    evals, evecs = np.linalg.eigh(gram)
    order = np.argsort(-evals, kind="stable")[:NUM_BETAS]
    evals, evecs = evals[order], evecs[:, order]
    basis = (D.T @ evecs) / np.sqrt(evals)  # unit columns
    std = np.sqrt(evals / (n - 1))
    dirs = basis * std
    # Sign convention: component 0 grows the hand; others have a positive largest entry.
    centred = (verts - verts.mean(0)).ravel()
    for k in range(NUM_BETAS):
        ref = centred @ dirs[:, k] if k == 0 else dirs[np.argmax(np.abs(dirs[:, k])), k]
        if ref < 0:
            dirs[:, k] = -dirs[:, k]
    explained = evals / np.sum(D * D)
    return dirs.reshape(len(verts), 3, NUM_BETAS), explained


# ---------------------------------------------------------------- vertex groups


def vertex_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(V, 3)`` area-weighted unit vertex normals (outward for CCW faces)."""
    fn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    n = np.zeros_like(verts)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return _unit(n)


_PULP_SIZE = 20
_THUMB_PAD_ROLL_DEG = 50.0
"""The thumb pad faces the fingers: palmar (−y) rolled toward −z."""


def vertex_groups(verts: np.ndarray, faces: np.ndarray, weights: np.ndarray, skel: Skeleton) -> dict[str, np.ndarray]:
    """Fingertip, pulp, dorsum and wrist-cap vertex groups."""
    normals = vertex_normals(verts, faces)
    groups: dict[str, np.ndarray] = {}
    for i, finger in enumerate(FINGERS):
        distal = FINGER_JOINTS[finger][2]
        on_distal = np.flatnonzero(weights[:, distal] > 0.9)
        pts = _chain_points(skel, i)
        u = _unit(pts[4] - pts[3])
        groups[f"tip_{finger}"] = np.array([on_distal[np.argmax(verts[on_distal] @ u)]])
        if finger == "thumb":
            roll = math.radians(_THUMB_PAD_ROLL_DEG)
            palmar = _unit(np.array([0.0, -math.cos(roll), -math.sin(roll)]))
        else:
            palmar = np.array([0.0, -1.0, 0.0])
        palmar = _unit(palmar - (palmar @ u) * u)
        centre = pts[3] + 0.55 * (pts[4] - pts[3]) + palmar * skel.radii[i][2]
        cand = on_distal[normals[on_distal] @ palmar > 0.3]
        d = np.linalg.norm(verts[cand] - centre, axis=1)
        groups[f"pulp_{finger}"] = np.sort(cand[np.argsort(d, kind="stable")[:_PULP_SIZE]])
    w = skel.joints[0]
    centre = 0.5 * (w + skel.joints[4])
    dorsal = np.flatnonzero((normals[:, 1] > 0.8) & (weights[:, 0] > 0.99))
    d = np.linalg.norm((verts[dorsal] - centre)[:, [0, 2]], axis=1)
    groups["dorsum"] = np.sort(dorsal[d < 0.02])
    groups["wrist_cap"] = np.flatnonzero(verts[:, 0] > w[0] + CAP_OFFSET - 1e-6)
    return groups


# ---------------------------------------------------------------- the model

EDGE_LENGTH = 0.0052
"""Target surface edge length of the level set, m."""


def build_open_model(seed: int = 0) -> HandModelData:
    """The open right-hand model; deterministic for a given ``seed`` (population sampling)."""
    skel = build_skeleton(mean_anthropometry())
    verts, faces = _extract_surface(skel, EDGE_LENGTH)
    weights = skinning_weights(verts, skel)
    regressor = joint_regressor(verts, weights, skel)
    shapedirs, _ = shape_space(verts, faces, weights, skel, POPULATION_SIZE, seed)
    return HandModelData(
        hand=HandSide.RIGHT,
        v_template=verts,
        shapedirs=shapedirs,
        posedirs=None,
        J_regressor=regressor,
        weights=weights,
        faces=faces,
        parents=JOINT_PARENTS.copy(),
        vertex_groups=vertex_groups(verts, faces, weights, skel),
        name=MODEL_NAME,
        source="builtin",
    )


DEFAULT_OUTPUT = Path(__file__).resolve().parent.parent / "data" / "open_hand_right.npz"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Regenerate the open MANO-format right-hand model.")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUTPUT, help="output .npz (default: the shipped file)")
    parser.add_argument("--seed", type=int, default=0, help="population sampling seed")
    args = parser.parse_args(argv)
    from fsglove_sdk.hand.open_model_io import save_model_npz

    data = build_open_model(args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_model_npz(data, args.out)
    print(f"wrote {args.out}: {data.num_vertices} vertices, {len(data.faces)} faces, {data.num_betas} betas")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
