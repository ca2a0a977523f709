"""Pictures of a calibrated take: plain arrays in, matplotlib ``Figure`` out.

Every function here is pure: it draws what it is given and touches no device,
file or global plotting state. Figures are built on ``matplotlib.figure.Figure``
directly (no pyplot), so they render headless with the Agg canvas and never
change the backend of a program that imports this module. ``save_png`` writes one.

3D views use the model frame (DESIGN §3: fingers along −x, back of the hand +y,
thumb toward +z, metres) drawn with the back of the hand up.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, JOINT_NAMES, NUM_JOINTS

FINGER_COLORS = {"thumb": "#d62728", "index": "#1f77b4", "middle": "#2ca02c", "ring": "#9467bd", "little": "#ff7f0e"}
"""One colour per finger, shared by every picture."""

PINCH_FINGERS = ("index", "middle", "ring", "little")
"""The calibration's pinch order (thumb against each), the order of ``pinch_gap_mm``."""

_JOINT_ROLES = ("MCP", "PIP", "DIP")
_THUMB_ROLES = ("CMC", "MCP", "IP")
_LIGHT = np.array([0.3, 0.5, 1.0]) / np.linalg.norm([0.3, 0.5, 1.0])


def view_points(model_p: np.ndarray) -> np.ndarray:
    """``(..., 3)`` model-frame points as plot coordinates ``(x, −z, y)``: the back of the hand (+y) points up.

    A rotation (determinant +1) about the x axis, not a swap of y and z: a swap is a reflection and
    would draw a right hand as a left one.
    """
    p = np.asarray(model_p, dtype=float)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def _equal_box(ax: Any, points: np.ndarray, margin: float = 0.01) -> None:
    lo, hi = np.nanmin(points, axis=0) - margin, np.nanmax(points, axis=0) + margin
    center, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2
    ax.set_xlim(center[0] - half, center[0] + half)
    ax.set_ylim(center[1] - half, center[1] + half)
    ax.set_zlim(center[2] - half, center[2] + half)
    ax.set_box_aspect((1, 1, 1))


def _bare_3d(ax: Any) -> None:
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_zticks([])
    # From above the fingertips, thumb side: fingers and thumb in view, not the wrist cap.
    ax.view_init(elev=40, azim=150)


def _shaded_mesh(ax: Any, faces: np.ndarray, vertices: np.ndarray, color: str) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    tris = view_points(vertices)[faces]
    normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    # Two-sided Lambert shading: enough depth cue to read a pose at a glance.
    shade = 0.35 + 0.65 * np.abs(normals @ _LIGHT)
    base = np.array([int(color[i : i + 2], 16) / 255 for i in (1, 3, 5)])
    ax.add_collection3d(Poly3DCollection(tris, facecolors=shade[:, None] * base, edgecolors="none"))


def hand_poses_figure(
    faces: np.ndarray,
    est_vertices: np.ndarray,
    true_vertices: np.ndarray | None = None,
    titles: Sequence[str] | None = None,
) -> Figure:
    """The calibrated hand mesh in K poses, above the ground-truth mesh in the same poses.

    Args:
        faces: ``(F, 3)`` triangle vertex indices.
        est_vertices: ``(K, V, 3)`` calibrated posed vertices, model frame, m.
        true_vertices: ``(K, V, 3)`` ground-truth posed vertices, or None (one row only).
        titles: K column titles (e.g. the time of each pose).
    """
    faces = np.asarray(faces, dtype=int)
    est = np.asarray(est_vertices, dtype=float)
    if est.ndim != 3 or est.shape[-1] != 3 or len(est) == 0:
        raise ValueError(f"est_vertices: expected (K, V, 3) with K >= 1, got {est.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min(initial=0) < 0 or faces.max(initial=0) >= est.shape[1]:
        raise ValueError(f"faces: expected (F, 3) indices below {est.shape[1]}, got shape {faces.shape}")
    true = None if true_vertices is None else np.asarray(true_vertices, dtype=float)
    if true is not None and true.shape != est.shape:
        raise ValueError(f"true_vertices: shape {true.shape} does not match est_vertices {est.shape}")
    K = len(est)
    titles = list(titles) if titles is not None else [f"pose {k + 1}" for k in range(K)]
    if len(titles) != K:
        raise ValueError(f"titles: {len(titles)} given for {K} poses")
    rows = [("calibrated", est, "#c8a27a")] + ([("ground truth", true, "#8fa8c8")] if true is not None else [])
    fig = Figure(figsize=(3.2 * K, 3.3 * len(rows)), layout="constrained")
    for k in range(K):
        points = np.concatenate([view_points(r[1][k]) for r in rows])
        err_mm = None if true is None else float(np.linalg.norm(est[k] - true[k], axis=-1).mean() * 1e3)
        for r, (label, verts, color) in enumerate(rows):
            ax = fig.add_subplot(len(rows), K, r * K + k + 1, projection="3d")
            _shaded_mesh(ax, faces, verts[k], color)
            _equal_box(ax, points)
            _bare_3d(ax)
            title = f"{titles[k]}\n{label}" if r == 0 else label
            if r == 1 and err_mm is not None:
                title += f" (mean vertex error {err_mm:.1f} mm)"
            ax.set_title(title, fontsize=9)
    return fig


def model_comparison_figure(rows: Sequence[tuple[str, np.ndarray, np.ndarray]], titles: Sequence[str]) -> Figure:
    """Hand models side by side: one row per model, one column per pose.

    Args:
        rows: ``(label, faces (F, 3), vertices (K, V, 3))`` per model, model frame, m; models may
            differ in vertex and face count.
        titles: K column titles (the poses).
    """
    if not rows:
        raise ValueError("rows: at least one model to draw")
    K = len(titles)
    for label, faces, verts in rows:
        if np.ndim(verts) != 3 or np.shape(verts)[0] != K or np.shape(verts)[2] != 3:
            raise ValueError(f"{label}: expected vertices (K={K}, V, 3), got {np.shape(verts)}")
        if np.ndim(faces) != 2 or np.shape(faces)[1] != 3 or np.max(faces) >= np.shape(verts)[1]:
            raise ValueError(f"{label}: faces must be (F, 3) indices below {np.shape(verts)[1]}")
    fig = Figure(figsize=(3.2 * K, 3.2 * len(rows)), layout="constrained")
    for r, (label, faces, verts) in enumerate(rows):
        for k in range(K):
            ax = fig.add_subplot(len(rows), K, r * K + k + 1, projection="3d")
            _shaded_mesh(ax, np.asarray(faces, dtype=int), np.asarray(verts[k], dtype=float), "#c8a27a")
            _equal_box(ax, view_points(np.asarray(verts[k], dtype=float)))
            _bare_3d(ax)
            # From the thumb side and the fingertips: the thumb and the pinch in view.
            ax.view_init(elev=25, azim=-120)
            ax.set_title(f"{label}: {titles[k]}", fontsize=9)
    return fig


def robot_vs_human_figure(
    human_keypoints: np.ndarray,
    robot_chains: Mapping[str, np.ndarray],
    robot_targets: Mapping[str, np.ndarray] | None = None,
    human_title: str = "human hand",
    robot_title: str = "robot hand",
) -> Figure:
    """The human hand skeleton next to the robot hand's stick figure, both in one frame.

    Every input is in the same frame (the robot base frame, e.g. from ``report.robot_pose``) and
    both panels share one view and one box, so positions compare by eye; the robot panel also
    shows the human hand faintly.

    Args:
        human_keypoints: ``(21, 3)`` OpenPose-order keypoints, m.
        robot_chains: Finger name → ``(K, 3)`` points from the palm through each joint to the
            tip, m. Chains named after a human finger get its colour.
        robot_targets: Finger name → ``(3,)`` tip target, m (drawn as crosses).
        human_title, robot_title: Panel titles.
    """
    kp = np.asarray(human_keypoints, dtype=float)
    if kp.shape != (21, 3):
        raise ValueError(f"human_keypoints: expected (21, 3), got {kp.shape}")
    chains = {name: np.asarray(c, dtype=float) for name, c in robot_chains.items()}
    for name, c in chains.items():
        if c.ndim != 2 or c.shape[1] != 3 or len(c) < 2:
            raise ValueError(f"robot_chains[{name!r}]: expected (K, 3) with K >= 2, got {c.shape}")
    if not chains:
        raise ValueError("robot_chains: no finger to draw")
    targets = {name: np.asarray(t, dtype=float).reshape(3) for name, t in (robot_targets or {}).items()}
    box = np.vstack([kp, *chains.values(), *(t[None] for t in targets.values())])
    fig = Figure(figsize=(9, 4.5), layout="constrained")

    def human(ax: Any, faint: bool) -> None:
        for f, finger in enumerate(FINGERS):
            chain = kp[[0, 1 + 4 * f, 2 + 4 * f, 3 + 4 * f, 4 + 4 * f]]
            ax.plot(*chain.T, "-o", color=FINGER_COLORS[finger], lw=1.0 if faint else 2.5, ms=1.5 if faint else 3,
                    alpha=0.3 if faint else 1.0, label=None if faint else finger)  # fmt: skip

    ax = fig.add_subplot(1, 2, 1, projection="3d")
    human(ax, faint=False)
    _equal_box(ax, box)
    _bare_3d(ax)
    ax.set_title(human_title, fontsize=10)
    ax.legend(loc="upper left", fontsize=7)

    ax = fig.add_subplot(1, 2, 2, projection="3d")
    human(ax, faint=True)
    bases = np.array([c[0] for c in chains.values()])
    ax.plot(*np.vstack([bases, bases[:1]]).T, "-", color="0.4", lw=1.5)
    for name, c in chains.items():
        ax.plot(*c.T, "-o", color=FINGER_COLORS.get(name, "0.3"), lw=2.5, ms=3, label=name)
    for name, t in targets.items():
        ax.plot(*t[:, None], "x", color=FINGER_COLORS.get(name, "0.3"), ms=8, mew=2)
    _equal_box(ax, box)
    _bare_3d(ax)
    ax.set_title(robot_title, fontsize=10)
    ax.legend(loc="upper left", fontsize=7)
    return fig


def _joint_label(joint: int) -> str:
    name = JOINT_NAMES[joint]
    finger = name.rstrip("0123")
    roles = _THUMB_ROLES if finger == "thumb" else _JOINT_ROLES
    return f"{roles[FINGER_JOINTS[finger].index(joint)]} ({name})"


def _check_timeline(times_s: np.ndarray, values: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times_s, dtype=float)
    v = np.asarray(values, dtype=float)
    if t.ndim != 1 or v.shape != (len(t), NUM_JOINTS - 1):
        raise ValueError(f"{what}: expected times (T,) and values (T, 15), got {t.shape} and {v.shape}")
    if len(t) == 0:
        raise ValueError(f"{what}: no samples to draw")
    return t, v


def _finger_timeline(
    times_s: np.ndarray, values: np.ndarray, ylabel: str, reference: np.ndarray | None, stats: bool
) -> Figure:
    fig = Figure(figsize=(10, 9), layout="constrained")
    axes = fig.subplots(len(FINGERS), 1, sharex=True)
    styles = ("-", "--", ":")
    for ax, finger in zip(axes, FINGERS):
        for joint, style in zip(FINGER_JOINTS[finger], styles):
            column = values[:, joint - 1]
            ax.plot(times_s, column, style, color=FINGER_COLORS[finger], lw=1.2, label=_joint_label(joint))
            if reference is not None:
                ax.plot(times_s, reference[:, joint - 1], style, color="0.55", lw=0.9)
        title = finger
        if stats:
            finite = values[:, [j - 1 for j in FINGER_JOINTS[finger]]]
            finite = finite[np.isfinite(finite)]
            if finite.size:
                title += f"  (mean {finite.mean():.1f}°, p95 {np.percentile(finite, 95):.1f}°)"
        ax.set_title(title, fontsize=9, loc="left")
        ax.set_ylabel(ylabel, fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    axes[-1].set_xlabel("time (s)")
    if reference is not None:
        axes[0].plot([], [], "-", color="0.55", lw=0.9, label="ground truth")
        axes[0].legend(loc="upper right", fontsize=7, ncol=4)
    return fig


def joint_error_timeline_figure(times_s: np.ndarray, error_deg: np.ndarray) -> Figure:
    """Joint-angle error against ground truth over time, one panel per finger.

    Args:
        times_s: ``(T,)`` time of each frame, s.
        error_deg: ``(T, 15)`` geodesic error of MANO joints 1..15 (column j-1 is joint j), degrees;
            NaN where no ground truth matched.
    """
    t, e = _check_timeline(times_s, error_deg, "joint_error_timeline_figure")
    fig = _finger_timeline(t, e, "error (°)", None, stats=True)
    fig.suptitle("joint-angle error against ground truth")
    return fig


def joint_angle_timeline_figure(times_s: np.ndarray, angle_deg: np.ndarray, true_angle_deg: np.ndarray | None = None) -> Figure:
    """Joint rotation angles over time, one panel per finger; ground truth in grey when given.

    Args:
        times_s: ``(T,)`` time of each frame, s.
        angle_deg: ``(T, 15)`` rotation angle of MANO joints 1..15 from the flat hand (|axis-angle|), degrees.
        true_angle_deg: ``(T, 15)`` the same from ground truth, or None.
    """
    t, a = _check_timeline(times_s, angle_deg, "joint_angle_timeline_figure")
    ref = None if true_angle_deg is None else _check_timeline(times_s, true_angle_deg, "true_angle_deg")[1]
    fig = _finger_timeline(t, a, "angle (°)", ref, stats=False)
    fig.suptitle("joint rotation from the flat hand")
    return fig


def calibration_residuals_figure(
    residuals: Mapping[str, Any],
    hold_limit_deg: float | None = None,
    hinge_limit_deg: float | None = None,
) -> Figure:
    """A profile's calibration residuals: per-IMU hold residuals, hinge residuals, hold spread, pinch gaps.

    Args:
        residuals: ``CalibrationProfile.residuals`` (``hold_residual_deg``: step → 16 values is required;
            ``hinge_residual_deg`` (16,), ``hold_spread_deg``, ``heading_spread_deg``, ``pinch_gap_mm`` optional).
        hold_limit_deg, hinge_limit_deg: Refusal limits drawn as dashed lines.
    """
    holds = residuals.get("hold_residual_deg")
    if not isinstance(holds, Mapping) or not holds:
        raise ValueError("residuals: 'hold_residual_deg' (step → 16 per-IMU values) is missing or empty")
    hold = {}
    for step, values in holds.items():
        v = np.asarray(values, dtype=float)
        if v.shape != (NUM_JOINTS,):
            raise ValueError(f"residuals: hold_residual_deg[{step!r}] must hold 16 values, got shape {v.shape}")
        hold[str(step)] = v
    panels = ["hold", "hinge"]
    if isinstance(residuals.get("hold_spread_deg"), Mapping) and residuals["hold_spread_deg"]:
        panels.append("spread")
    if residuals.get("pinch_gap_mm"):
        panels.append("pinch")
    fig = Figure(figsize=(11, 2.7 * len(panels) + 0.5), layout="constrained")
    axes = fig.subplots(len(panels), 1)
    imu_labels = [f"{k} {JOINT_NAMES[k]}" for k in range(NUM_JOINTS)]
    x = np.arange(NUM_JOINTS)

    def grouped(ax: Any, table: Mapping[str, np.ndarray], ylabel: str) -> None:
        width = 0.8 / len(table)
        for i, (step, v) in enumerate(table.items()):
            ax.bar(x + (i - (len(table) - 1) / 2) * width, v, width, label=step)
        ax.set_xticks(x, imu_labels, rotation=45, ha="right", fontsize=8)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=7, ncol=len(table))

    ax = axes[0]
    grouped(ax, hold, "residual (°)")
    if hold_limit_deg is not None:
        ax.axhline(hold_limit_deg, ls="--", color="crimson", lw=1, label="refused above")
        ax.legend(fontsize=7, ncol=len(hold) + 1)
    heading = residuals.get("heading_spread_deg")
    suffix = f"; IMU heading spread {float(heading):.1f}°" if isinstance(heading, (int, float)) else ""
    ax.set_title(f"reference-hold residual per IMU (disagreement with the solved calibration){suffix}", fontsize=9, loc="left")

    ax = axes[1]
    hinge = np.asarray(residuals.get("hinge_residual_deg") or [np.nan] * NUM_JOINTS, dtype=float)
    if hinge.shape != (NUM_JOINTS,):
        raise ValueError(f"residuals: hinge_residual_deg must hold 16 values, got shape {hinge.shape}")
    measured = np.isfinite(hinge)
    ax.bar(x[measured], hinge[measured], 0.6, color="#4c72b0")
    for k in x[~measured]:
        ax.text(k, 0.0, "n/a", ha="center", va="bottom", fontsize=7, color="0.5")
    if hinge_limit_deg is not None:
        ax.axhline(hinge_limit_deg, ls="--", color="crimson", lw=1, label="refused above")
        ax.legend(fontsize=7)
    ax.set_xticks(x, imu_labels, rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("RMS twist/spread (°)", fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("hinge residual per joint over the functional motion (n/a: not measured)", fontsize=9, loc="left")

    if "spread" in panels:
        ax = axes[panels.index("spread")]
        spread = {str(s): np.asarray(v, dtype=float).reshape(-1)[:NUM_JOINTS] for s, v in residuals["hold_spread_deg"].items()}
        grouped(ax, spread, "spread (°)")
        ax.set_title("orientation spread within each hold (how still the hand was)", fontsize=9, loc="left")
    if "pinch" in panels:
        ax = axes[panels.index("pinch")]
        gaps = np.asarray(residuals["pinch_gap_mm"], dtype=float).reshape(-1)
        names = [f"thumb–{f}" for f in PINCH_FINGERS] if len(gaps) == len(PINCH_FINGERS) else [f"pinch {i + 1}" for i in range(len(gaps))]
        colors = [FINGER_COLORS[f] for f in PINCH_FINGERS] if len(gaps) == len(PINCH_FINGERS) else None
        ax.bar(names, gaps, 0.5, color=colors)
        ax.set_ylabel("gap (mm)", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        fallback = " — shape fell back to β = 0" if residuals.get("shape_fallback") else ""
        ax.set_title(f"fingertip gap left in each pinch with the solved shape{fallback}", fontsize=9, loc="left")
    fig.suptitle("calibration residuals")
    return fig


def save_png(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Render ``fig`` to a PNG file (parent folders created) and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png")
    return path
