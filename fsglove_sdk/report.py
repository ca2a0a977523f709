"""The pictures of a take: replay glove frames through a profile and draw what the data allow.

``report_recording`` reads an MCAP recording (the fsglove-exporters plugin's
reader), replays each hand's glove frames through ``HandTracker`` with the
profile stored in the file or given, and writes PNGs plus ``report.md``.
Comparisons with ground truth are drawn only when a ground-truth file is found:
an ``.npz`` holding ``host_time_ns (T,)`` and ``pose (T, 16, 3)`` (what
``GroundTruth.save`` writes; an optional ``betas (S,)`` gives the true shape),
by default ``<recording>.truth.npz`` next to the recording. Without one, the
report shows the residuals, the joint angles over time and the posed mesh, and
says that no accuracy could be measured.

``write_pictures`` draws one ``HandTake`` and serves any pipeline that has the
arrays (the demo, a notebook).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.datamodel import GloveFrame, HandSide
from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, HandModelData
from fsglove_sdk.hand_stream import HandFrame, HandTracker

TRUTH_SUFFIX = ".truth.npz"
"""Ground truth found next to a recording: ``take.mcap`` → ``take.truth.npz``."""

TRUTH_TOLERANCE_NS = 6_000_000
"""Largest time difference between a frame and the ground-truth record it is compared with."""

ROBOTS = {HandSide.RIGHT: "leap_right", HandSide.LEFT: "leap_left"}
"""Robot hand drawn next to each human hand."""

_ROBOT_WARMUP_FRAMES = 200


class ReportError(ValueError):
    """Input the report cannot use; the message names the file and what is wrong."""


@dataclass(frozen=True)
class GroundTruthTrack:
    """True poses by host time.

    Attributes:
        times_ns: ``(N,)`` increasing host times, ns.
        poses: ``(N, 16, 3)`` MANO axis-angle, rad.
        betas: ``(S,)`` true shape, or None when the file does not hold it.
        hand: Hand side the file is of, or None when it does not say.
    """

    times_ns: np.ndarray
    poses: np.ndarray
    betas: np.ndarray | None = None
    hand: HandSide | None = None

    def match(self, times_ns: np.ndarray, tolerance_ns: int = TRUTH_TOLERANCE_NS) -> np.ndarray:
        """``(T, 16, 3)`` true pose nearest each of ``times_ns (T,)``; NaN where none is within ``tolerance_ns``."""
        t = np.asarray(times_ns, dtype=np.int64)
        out = np.full((len(t), 16, 3), np.nan)
        if len(self.times_ns) == 0 or len(t) == 0:
            return out
        i = np.searchsorted(self.times_ns, t)
        lo, hi = np.clip(i - 1, 0, len(self.times_ns) - 1), np.clip(i, 0, len(self.times_ns) - 1)
        nearest = np.where(np.abs(self.times_ns[lo] - t) <= np.abs(self.times_ns[hi] - t), lo, hi)
        ok = np.abs(self.times_ns[nearest] - t) <= tolerance_ns
        out[ok] = self.poses[nearest[ok]]
        return out


def load_truth(path: str | os.PathLike) -> GroundTruthTrack:
    """Read a ground-truth ``.npz``; ``ReportError`` names the file and the missing or malformed key."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise ReportError(f"{path}: not a readable ground-truth .npz ({exc})") from None
    for key in ("host_time_ns", "pose"):
        if key not in arrays:
            raise ReportError(f"{path}: ground truth has no {key!r} array (has {sorted(arrays)})")
    times = np.asarray(arrays["host_time_ns"], dtype=np.int64)
    poses = np.asarray(arrays["pose"], dtype=float)
    if times.ndim != 1 or poses.shape != (len(times), 16, 3):
        raise ReportError(f"{path}: expected host_time_ns (N,) and pose (N, 16, 3), got {times.shape} and {poses.shape}")
    if np.any(np.diff(times) < 0):
        raise ReportError(f"{path}: host_time_ns is not in time order")
    if not np.isfinite(poses).all():
        raise ReportError(f"{path}: pose holds non-finite values")
    betas = np.asarray(arrays["betas"], dtype=float).reshape(-1) if "betas" in arrays else None
    hand = None
    if "hand" in arrays:
        try:
            hand = HandSide.parse(str(arrays["hand"]))
        except ValueError as exc:
            raise ReportError(f"{path}: field 'hand': {exc}") from None
    return GroundTruthTrack(times, poses, betas, hand)


@dataclass(frozen=True)
class HandTake:
    """One hand's calibrated take, ready to draw.

    Attributes:
        profile: The profile it was calibrated with.
        frames: The calibrated frames, time order.
        true_poses: ``(T, 16, 3)`` matched ground truth, NaN rows where none; None without ground truth.
        true_betas: ``(S,)`` true shape, or None (the truth mesh then uses the profile's shape).
    """

    profile: CalibrationProfile
    frames: list[HandFrame]
    true_poses: np.ndarray | None = None
    true_betas: np.ndarray | None = None

    @property
    def times_ns(self) -> np.ndarray:
        return np.array([f.frame_time_ns for f in self.frames], dtype=np.int64)

    @property
    def poses(self) -> np.ndarray:
        """``(T, 16, 3)`` calibrated poses, rad."""
        return np.stack([f.pose for f in self.frames]) if self.frames else np.empty((0, 16, 3))

    @property
    def valid(self) -> np.ndarray:
        """``(T, 16)`` joint validity."""
        return np.stack([f.joint_valid for f in self.frames]) if self.frames else np.empty((0, 16), bool)


def replay(frames: Iterable[GloveFrame], profile: CalibrationProfile, model: HandModelData) -> list[HandFrame]:
    """Calibrate glove frames of ``profile``'s hand (other hands skipped) in order."""
    tracker = HandTracker(profile, model)
    return [tracker.process(f) for f in frames if HandSide.parse(f.hand) is profile.hand]


def joint_error_deg(take: HandTake) -> np.ndarray:
    """``(T, 15)`` geodesic error of joints 1..15 against ground truth, deg; NaN where unmatched or invalid."""
    from fsglove_sdk.metrics import joint_angle_error

    if take.true_poses is None:
        raise ValueError("joint_error_deg: the take has no ground truth")
    est, true = take.poses, take.true_poses
    err = np.full((len(est), 15), np.nan)
    ok = np.isfinite(true).all(axis=(1, 2))
    if ok.any():
        err[ok] = np.rad2deg(joint_angle_error(est[ok, 1:], true[ok, 1:]))
    err[~take.valid[:, 1:]] = np.nan
    return err


def pick_pose_frames(poses: np.ndarray, count: int, usable: np.ndarray | None = None) -> np.ndarray:
    """Indices of ``count`` frames spread through ``poses (T, 16, 3)``: the most-bent frame in each equal time slice.

    ``usable (T,)`` restricts the choice (frames with every joint valid and, if any, ground truth).
    """
    T = len(poses)
    usable = np.ones(T, bool) if usable is None else np.asarray(usable, bool)
    bend = np.linalg.norm(poses[:, 1:], axis=-1).sum(axis=1)
    picks = []
    for chunk in np.array_split(np.arange(T), max(count, 1)):
        chunk = chunk[usable[chunk]]
        if len(chunk):
            picks.append(int(chunk[np.argmax(bend[chunk])]))
    return np.array(picks, dtype=int)


def robot_pose(frames: Sequence[HandFrame], index: int, robot: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray, str]:
    """Retarget onto ``robot`` up to frame ``index``: ``(chains, tip targets, human keypoints, robot name)``.

    All in the robot base frame, m: the chains ``(K, 3)`` and targets ``(3,)`` per human finger name,
    the frame's ``(21, 3)`` human keypoints placed by the retargeter's palm alignment
    (``MinkRetargeter.human_keypoints``), so the two hands can be compared by eye.
    Raises ``ImportError`` when the fsglove-retarget plugin is not installed.
    """
    from fsglove_retarget.retargeter import MinkRetargeter
    from fsglove_retarget.robot import chain_points, palm_pose

    retargeter = MinkRetargeter(robot)
    # The IK's step bound needs a run-up from the relaxed posture to reach the frame's pose.
    result = None
    for frame in frames[max(0, index - _ROBOT_WARMUP_FRAMES) : index + 1]:
        result = retargeter.step(frame)
    hand = retargeter.hand
    world_R_palm, world_p_palm = palm_pose(hand)
    human = {f.name: f.human for f in retargeter.config.fingers}
    chains = {human[name]: chain_points(hand, name, result.positions) for name in hand.tip_sites}
    targets = {human[name]: world_R_palm @ t + world_p_palm for name, t in result.targets.items()}
    return chains, targets, retargeter.human_keypoints(frames[index]), retargeter.config.name


@dataclass
class PictureSet:
    """What ``write_pictures`` produced for one hand.

    Attributes:
        hand: Hand side.
        pictures: Picture name → PNG path.
        notes: What could not be drawn, and why.
        summary: Name → formatted figure (frames, accuracy when ground truth exists).
    """

    hand: HandSide
    pictures: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    summary: dict[str, str] = field(default_factory=dict)


def write_pictures(take: HandTake, model: HandModelData, out_dir: str | os.PathLike, robot: str | None = "auto",
                   n_poses: int = 4) -> PictureSet:  # fmt: skip
    """Draw one take into ``out_dir`` (``<picture>_<hand>.png``).

    Args:
        take: The calibrated take (at least one frame).
        model: Hand model of the take's hand (its faces and shape space).
        out_dir: Folder for the PNGs.
        robot: Robot hand to retarget onto (``"auto"``: LEAP of the same side; None: skip).
        n_poses: Poses in the mesh picture.
    """
    from fsglove_sdk import pictures
    from fsglove_sdk.calibration.calibrate import CalibrationLimits
    from fsglove_sdk.hand.fast import FastHand

    hand = take.profile.hand
    out = Path(out_dir)
    result = PictureSet(hand)
    if not take.frames:
        raise ValueError(f"{hand.value} hand: the take has no frames to draw")

    def save(name: str, fig) -> None:
        result.pictures[name] = pictures.save_png(fig, out / f"{name}_{hand.value}.png")

    res = take.profile.residuals
    if isinstance(res.get("hold_residual_deg"), dict) and res["hold_residual_deg"]:
        limits = CalibrationLimits()
        save("calibration_residuals", pictures.calibration_residuals_figure(res, limits.hold_residual_deg, limits.hinge_residual_deg))
    else:
        result.notes.append("the profile holds no calibration residuals (it was not made by 'fsglove calibrate'); no residual picture")

    times_ns = take.times_ns
    times_s = (times_ns - times_ns[0]) / 1e9
    poses, valid = take.poses, take.valid
    result.summary["frames"] = str(len(poses))
    angle = np.rad2deg(np.linalg.norm(poses[:, 1:], axis=-1))
    angle[~valid[:, 1:]] = np.nan
    has_truth = take.true_poses is not None and np.isfinite(take.true_poses).all(axis=(1, 2)).any()
    if has_truth:
        err = joint_error_deg(take)
        compared = np.isfinite(err).all(axis=1)
        result.summary["frames compared with ground truth"] = str(int(compared.sum()))
        result.summary["joint-angle error mean / p95"] = f"{np.nanmean(err):.2f}° / {np.nanpercentile(err, 95):.2f}°"
        for finger in FINGERS:
            cols = [j - 1 for j in FINGER_JOINTS[finger]]
            result.summary[f"{finger} error mean"] = f"{np.nanmean(err[:, cols]):.2f}°"
        save("joint_error", pictures.joint_error_timeline_figure(times_s, err))
        true_angle = np.rad2deg(np.linalg.norm(take.true_poses[:, 1:], axis=-1))
        save("joint_angles", pictures.joint_angle_timeline_figure(times_s, angle, true_angle))
    else:
        result.notes.append("no ground truth for this take: joint-angle accuracy cannot be measured; showing joint angles and the posed mesh only")
        save("joint_angles", pictures.joint_angle_timeline_figure(times_s, angle))

    usable = valid.all(axis=1)
    if has_truth:
        usable &= np.isfinite(take.true_poses).all(axis=(1, 2))
    picks = pick_pose_frames(poses, n_poses, usable)
    if len(picks) == 0:
        result.notes.append("no frame with every joint valid: no mesh or robot picture")
        return result
    est_hand = FastHand(model, take.profile.betas)
    est_v, _, _ = est_hand.forward(poses[picks])
    true_v = None
    if has_truth:
        if take.true_betas is None:
            result.notes.append("the ground truth holds no shape: the ground-truth mesh uses the profile's shape (pose comparison only)")
        true_v, _, _ = FastHand(model, take.true_betas if take.true_betas is not None else take.profile.betas).forward(take.true_poses[picks])
    titles = [f"t = {times_s[i]:.1f} s" for i in picks]
    save("hand_poses", pictures.hand_poses_figure(model.faces, est_v, true_v, titles))

    if robot is None:
        return result
    robot_name = ROBOTS[hand] if robot == "auto" else robot
    chosen = int(picks[np.argmax(np.linalg.norm(poses[picks, 1:], axis=-1).sum(axis=1))])
    try:
        chains, targets, human, name = robot_pose(take.frames, chosen, robot_name)
    except ImportError:
        result.notes.append("the fsglove-retarget plugin is not installed: no robot picture")
        return result
    save("robot_vs_human", pictures.robot_vs_human_figure(human, chains, targets, f"human hand, t = {times_s[chosen]:.1f} s",
                                                          f"{name} retargeted (x: tip targets; faint: the human hand)"))  # fmt: skip
    return result


def report_recording(
    recording: str | os.PathLike,
    out_dir: str | os.PathLike,
    profiles: Sequence[CalibrationProfile] = (),
    truth: str | os.PathLike | None = None,
    hand: HandSide | str | None = None,
    robot: str | None = "auto",
    n_poses: int = 4,
    model_loader=None,
) -> list[PictureSet]:
    """Draw every hand of an MCAP recording into ``out_dir`` and write ``out_dir/report.md``.

    Args:
        recording: An ``.mcap`` written by ``fsglove record`` (or the MCAP exporter).
        out_dir: Folder for the pictures.
        profiles: Profiles that override those stored in the recording, by hand.
        truth: Ground-truth ``.npz``; default ``<recording>.truth.npz`` when it exists.
        hand: Only this hand.
        robot, n_poses: As in ``write_pictures``.
        model_loader: ``hand → HandModelData`` (default ``load_hand_model``).

    Raises:
        ReportError: Unreadable recording or truth, no frames, or a hand without a profile.
        ImportError: The fsglove-exporters plugin (the MCAP reader) is not installed.
    """
    from fsglove_exporters.mcap_reader import Recording, RecordingError

    from fsglove_sdk.hand import load_hand_model

    loader = model_loader or load_hand_model
    path = Path(recording)
    try:
        rec = Recording(path)
        stored = rec.profiles()
        frames = list(rec.glove_frames())
    except RecordingError as exc:
        raise ReportError(str(exc)) from None
    chosen = {**stored, **{p.hand: p for p in profiles}}
    hands = sorted({HandSide.parse(f.hand) for f in frames}, key=lambda h: h.value != "right")
    if hand is not None:
        hands = [h for h in hands if h is HandSide.parse(hand)]
    if not hands:
        raise ReportError(f"{path}: no glove frames" + (f" of the {HandSide.parse(hand).value} hand" if hand else ""))
    truth_path = Path(truth) if truth is not None else path.with_suffix(TRUTH_SUFFIX)
    track = load_truth(truth_path) if truth is not None or truth_path.is_file() else None
    out = Path(out_dir)
    sets = []
    for side in hands:
        if side not in chosen:
            raise ReportError(f"{path}: no calibration profile for the {side.value} hand; pass --profile")
        model = loader(side)
        calibrated = replay(frames, chosen[side], model)
        true_poses = true_betas = None
        if track is not None and track.hand in (None, side):
            true_poses = track.match(np.array([f.frame_time_ns for f in calibrated], dtype=np.int64))
            true_betas = track.betas
        take = HandTake(chosen[side], calibrated, true_poses, true_betas)
        pics = write_pictures(take, model, out, robot, n_poses)
        if track is not None and track.hand not in (None, side):
            pics.notes.append(f"the ground truth {truth_path.name} is of the {track.hand.value} hand")
        elif track is not None and not np.isfinite(true_poses).all(axis=(1, 2)).any():
            pics.notes.append(f"no frame is within {TRUTH_TOLERANCE_NS / 1e6:.0f} ms of a ground-truth record in {truth_path.name}")
        sets.append(pics)
    if rec.truncated:
        sets[0].notes.append(f"{path.name} ends early (the recorder did not finish); the report covers its complete chunks")
    write_markdown(sets, out / "report.md", path)
    return sets


def write_markdown(sets: Sequence[PictureSet], path: str | os.PathLike, recording: str | os.PathLike) -> Path:
    """``report.md``: per hand, the summary figures, the notes and the pictures (relative links)."""
    path = Path(path)
    lines = [f"# Report: {Path(recording).name}", ""]
    for s in sets:
        lines += [f"## {s.hand.value} hand", ""]
        lines += [f"- {k}: {v}" for k, v in s.summary.items()]
        lines += [f"- note: {n}" for n in s.notes]
        lines.append("")
        for name, pic in s.pictures.items():
            lines += [f"![{name.replace('_', ' ')}]({os.path.relpath(pic, path.parent)})", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path
