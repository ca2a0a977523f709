"""``fsglove export``: convert an MCAP recording offline through the hand stream into another format.

The recording's glove frames run through ``HandTracker`` with the profile given by
``--profile`` (or the one stored in the recording) and go to the exporter plugin
named by ``--to`` (``bvh``, ``openvr``, ``mcap`` or any installed one).

Tracker samples recorded with the take place the wrist: each hand's frames get
the dorsal tracker pose at their time, interpolated on the host clock the recorder
stamped both with (``fsglove record``), or on the tracker's own clock with the offset
the live session estimated when the recording says so (``tracker_clock`` and
``tracker_offset_ns`` in its ``fsglove.recording`` metadata, as the demo writes them):
the alignment the live path used. ``--tracker-body``
picks the rigid body per hand when the take holds several; ``--no-tracker``
ignores them. MCAP output keeps every tracker sample up to the last exported frame
time, also those the recorder wrote after the last glove frame.

A format that holds one hand (BVH) gets one file per hand, ``X_right.bvh`` and
``X_left.bvh`` for ``-o X.bvh``; when only one hand is exported the file is
``X.bvh`` exactly.

The output is never one of the inputs and never an existing file without
``--force``; it is written under a temporary name and renamed when the export
ends (also after Ctrl-C or damage in the recording: what was exported is kept).
Damaged chunks of the recording are skipped and reported unless ``--strict``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export",
        help="convert a recording to BVH, OpenVR-style JSON, MCAP or another installed format",
        description="Run a recording's glove frames through the calibrated hand stream and write them with an "
        "exporter plugin. A format that holds one hand (BVH) gets one file per hand.",
    )
    p.add_argument("recording", type=Path, help="an .mcap file written by 'fsglove record'")
    p.add_argument("--to", required=True, help="exporter plugin: bvh, openvr, mcap, ...")
    p.add_argument("-o", "--output", type=Path, default=None, help="output file (default: next to the recording)")
    p.add_argument("--profile", action="append", default=[], type=Path,
                   help="calibration profile (repeatable; default: the profiles stored in the recording)")  # fmt: skip
    p.add_argument("--hand", choices=("right", "left"), default=None, help="export only this hand")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="exporter option (VALUE parsed as JSON when it can be, e.g. scale=100, lines=true)")  # fmt: skip
    p.add_argument("--tracker-body", action="append", default=[], metavar="[HAND=]BODY",
                   help="tracker rigid body on the dorsum (per hand with HAND=; default: the only body recorded)")  # fmt: skip
    p.add_argument("--no-tracker", action="store_true", help="ignore recorded tracker samples (wrist at the model's rest position)")
    p.add_argument("--strict", action="store_true",
                   help="refuse a truncated or damaged recording instead of exporting what it holds")  # fmt: skip
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=run)


def _options(pairs: list[str]) -> dict[str, object]:
    from fsglove_sdk.cli.main import CliError

    out: dict[str, object] = {}
    for pair in pairs:
        key, eq, value = pair.partition("=")
        if not eq or not key:
            raise CliError(f"--option {pair!r}: expected KEY=VALUE")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _output_for(args: argparse.Namespace, suffix: str, hand: str | None) -> Path:
    base = args.output
    if base is None:
        stem = args.recording.with_suffix("")
        base = stem.with_name(stem.name + ("_export" if suffix == args.recording.suffix else "") + suffix)
    return base if hand is None else base.with_name(f"{base.stem}_{hand}{base.suffix}")


def tracker_bodies(specs: list[str], recorded: list[str]) -> dict[str | None, str]:
    """``--tracker-body`` values → ``{hand or None (every hand): body}``; the only recorded body by default."""
    from fsglove_sdk.cli.main import CliError

    out: dict[str | None, str] = {}
    for spec in specs:
        hand, eq, body = spec.rpartition("=")
        if eq and hand not in ("right", "left"):
            raise CliError(f"--tracker-body {spec!r}: expected BODY or HAND=BODY with HAND right or left")
        if not body:
            raise CliError(f"--tracker-body {spec!r}: empty body name")
        if body not in recorded:
            raise CliError(f"--tracker-body {spec!r}: the recording holds no samples of body {body!r} "
                           f"(recorded: {', '.join(recorded) or 'none'})")  # fmt: skip
        out[hand or None] = body
    if not out and len(recorded) == 1:
        out[None] = recorded[0]
    return out


def tracker_alignment(metadata: dict[str, dict[str, str]], source: object) -> tuple[str, int]:
    """``(clock, offset_ns)`` the recording's tracker samples are aligned on: ``("host", 0)`` unless its
    ``fsglove.recording`` metadata names ``tracker_clock`` (``host`` or ``tracker``) and ``tracker_offset_ns``."""
    from fsglove_sdk.cli.main import CliError

    meta = metadata.get("fsglove.recording", {})
    clock = meta.get("tracker_clock", "host")
    if clock not in ("host", "tracker"):
        raise CliError(f"{source}: metadata tracker_clock {clock!r} is neither 'host' nor 'tracker'")
    try:
        offset_ns = int(meta.get("tracker_offset_ns", "0"))
    except ValueError:
        raise CliError(f"{source}: metadata tracker_offset_ns {meta['tracker_offset_ns']!r} is not an integer (ns)") from None
    return clock, offset_ns


def tracker_buffers(poses: list, bodies: dict[str | None, str], clock: str = "host", offset_ns: int = 0) -> dict[str | None, object]:
    """One ``PoseBuffer`` per ``bodies`` entry holding every recorded sample of that body (on ``clock``, glove = pose + ``offset_ns``)."""
    from fsglove_sdk.tracking import PoseBuffer

    out = {}
    for key, body in bodies.items():
        buffer = PoseBuffer(body, clock=clock, offset_ns=offset_ns, capacity=max(len(poses), 1))
        for pose in poses:
            buffer.add(pose)
        out[key] = buffer
    return out


def run(args: argparse.Namespace) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from fsglove_sdk.calibration.profile import ProfileError, load_profile
    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.cli.outputs import PendingOutput, check_output
    from fsglove_sdk.datamodel import GloveFrame, HandSide, RigidBodyPose
    from fsglove_sdk.hand import load_hand_model
    from fsglove_sdk.hand_stream import HandTracker
    from fsglove_sdk.pipeline import TRACKER_HOLD_S
    from fsglove_sdk.plugin_api import GROUP_EXPORTERS
    from fsglove_sdk.registry import PluginError, load

    try:
        exporter_cls = load(GROUP_EXPORTERS, args.to)
        from fsglove_exporters.mcap_reader import Recording, RecordingError
    except PluginError as exc:
        raise CliError(str(exc)) from None
    except ImportError:
        raise CliError("reading recordings needs the fsglove-exporters plugin (pip install fsglove-exporters)") from None
    if getattr(exporter_cls, "live", False):
        raise CliError(f"--to {args.to}: a live sender, not a file format; use 'fsglove stream --{args.to}'"
                       if args.to == "vmc" else f"--to {args.to}: a live sender, not a file format; use 'fsglove stream'")  # fmt: skip
    options = _options(args.option)
    try:
        recording = Recording(args.recording, strict=args.strict)
        stored = recording.profiles()
        given = {p.hand: p for p in (load_profile(path) for path in args.profile)}
    except (RecordingError, ProfileError) as exc:
        raise CliError(str(exc)) from None
    profiles = {**stored, **given}
    try:
        recorded_poses = [] if args.no_tracker else list(recording.tracker_poses())
        clock, offset_ns = tracker_alignment(recording.metadata(), args.recording) if recorded_poses else ("host", 0)
    except RecordingError as exc:
        raise CliError(str(exc)) from None
    recorded_bodies = sorted({p.body for p in recorded_poses})
    bodies = tracker_bodies(args.tracker_body, recorded_bodies)
    if recorded_poses and not bodies:
        raise CliError(f"{args.recording}: tracker samples of several bodies ({', '.join(recorded_bodies)}); "
                       "pass --tracker-body [HAND=]BODY or --no-tracker")  # fmt: skip
    buffers = tracker_buffers(recorded_poses, bodies, clock, offset_ns)
    tracked = 0
    last_time_ns: int | None = None
    if recording.truncated:
        print(f"fsglove export: warning: {args.recording} ends early (the recorder did not finish); "
              f"exporting what its complete chunks hold", file=sys.stderr)  # fmt: skip
    hands = [HandSide.parse(args.hand)] if args.hand else None
    trackers = {}
    total = recording.glove_frame_count()
    per_hand_files = args.to == "bvh"
    exporters: dict[object, object] = {}
    outputs: list[PendingOutput] = []
    inputs = [args.recording, *args.profile]
    pending_poses: list = []
    written = 0
    keep = False
    try:
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn()) as bar:
            task = bar.add_task(f"export {args.recording.name} → {args.to}", total=total)
            for message in recording.messages():
                value = message.value
                if not isinstance(value, GloveFrame):
                    if args.to == "mcap" and isinstance(value, RigidBodyPose):
                        pending_poses.append(value)
                    continue
                bar.advance(task)
                hand = value.hand
                if hands is not None and hand not in hands:
                    continue
                if hand not in trackers:
                    if hand not in profiles:
                        raise CliError(f"{args.recording}: no calibration profile for the {hand.value} hand; "
                                       f"pass --profile or record with --profile")  # fmt: skip
                    try:
                        trackers[hand] = HandTracker(profiles[hand], load_hand_model(hand))
                    except (ValueError, FileNotFoundError) as exc:
                        raise CliError(f"{hand.value} hand: {exc}") from None
                key = hand if per_hand_files else None
                if key not in exporters:
                    per_hand = per_hand_files and args.hand is None
                    out = _output_for(args, exporter_cls.file_suffix, hand.value if per_hand else None)
                    check_output(out, inputs, args.force)
                    extra = {"profiles": list(profiles.values())} if args.to == "mcap" else {}
                    try:
                        pending = PendingOutput(out)
                        outputs.append(pending)
                        exporters[key] = exporter_cls(str(pending.path), {**extra, **options})
                    except (OSError, ValueError) as exc:
                        raise CliError(f"{out}: {exc}") from None
                exporter = exporters[key]
                if args.to == "mcap":
                    for pose in pending_poses:
                        exporter.write(pose)
                    pending_poses.clear()
                if args.to == "mcap" or getattr(exporter_cls, "raw", False):
                    exporter.write(value)
                buffer = buffers.get(hand.value, buffers.get(None))
                # As live: a frame just past the newest recorded sample (the end of the take) holds it.
                pose = None if buffer is None else buffer.at(value.frame_time_ns, hold_s=TRACKER_HOLD_S)
                hand_frame = trackers[hand].process(value, pose)
                tracked += bool(hand_frame.tracked)
                exporter.write(hand_frame)
                last_time_ns = value.frame_time_ns if last_time_ns is None else max(last_time_ns, value.frame_time_ns)
                written += 1
            if args.to == "mcap" and exporters and last_time_ns is not None:
                # Samples the recorder wrote after the last glove frame still belong to the take up to its end.
                exporter = next(iter(exporters.values()))
                for pose in pending_poses:
                    if pose.host_time_ns <= last_time_ns:
                        exporter.write(pose)
                pending_poses.clear()
        keep = True
    except KeyboardInterrupt:
        keep = True
        raise
    except RecordingError as exc:
        keep = True
        raise CliError(f"{exc} (frames exported before it are kept)") from None
    finally:
        for exporter in exporters.values():
            exporter.close()
        if keep and written and per_hand_files and args.hand is None and len(outputs) == 1:
            # One hand in the take: the file is the name given, not NAME_hand.
            single = _output_for(args, exporter_cls.file_suffix, None)
            try:
                check_output(single, inputs, args.force)
                outputs[0].target = single
            except CliError as exc:
                print(f"fsglove export: warning: {exc}; keeping {outputs[0].target}", file=sys.stderr)
        for pending in outputs:
            if keep and written:
                pending.commit()
            else:
                pending.discard()
    for d in recording.damage:
        print(f"fsglove export: warning: {args.recording}: skipped a damaged record at byte {d.offset} ({d.reason})", file=sys.stderr)
    for reason in recording.skipped_messages:
        print(f"fsglove export: warning: skipped a message: {reason}", file=sys.stderr)
    if not written:
        raise CliError(f"{args.recording}: no glove frames" + (f" of the {args.hand} hand" if args.hand else "") + " to export")
    if recorded_poses:
        print(f"{tracked} of {written} frames tracked ({len(recorded_poses)} tracker samples of {', '.join(recorded_bodies)})")
    targets = {str(pending.path): pending.target for pending in outputs}
    for exporter in exporters.values():
        if getattr(exporter, "resampled", False):  # BVH: one frame time for the take, so a jittery one is resampled
            print(f"{targets.get(exporter.path, exporter.path)}: frame intervals jitter; resampled to "
                  f"{1 / exporter.frame_time_s():.6g} Hz")  # fmt: skip
    for pending in outputs:
        print(f"wrote {pending.target}")
    return 0
