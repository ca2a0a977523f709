"""``fsglove view``: the live web viewer (calibration guide, posed hand, retargeted robot, IMU health)."""

from __future__ import annotations

import argparse

from fsglove_sdk.cli.stream_cmd import add_sender_arguments


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("view", help="live web viewer: calibrate, then watch the hand and the robot")
    p.add_argument("--source", default="sim:right,script=calibration",
                   help="glove source (see fsglove monitor; sim:right,script=guided is a simulated user who holds each "
                        "pose until the guide has captured it)")
    p.add_argument("--profile", help="calibration profile (.json); without one the viewer guides a calibration")
    p.add_argument("--output", default="profile.json", help="where 'Accept and save' writes a new profile (default profile.json)")
    p.add_argument("--robot", default="auto", help="leap_right, leap_left, a robot config .toml, none, or auto (LEAP of the hand's side)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="port to serve on (default 8080; 0 picks a free one)")
    p.add_argument("--fps", type=float, default=30.0, help="scene update limit, Hz (default 30)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--mano-dir", help="directory with MANO_RIGHT.pkl / MANO_LEFT.pkl (default: open model)")
    add_sender_arguments(p, ("foxglove",))
    p.set_defaults(func=run)


def retargeter_factory(robot: str):
    """Hand model → mink retargeter onto ``--robot`` (None for ``none``), from the plugin registry."""
    if robot == "none":
        return None

    def make(model):
        from fsglove_sdk.plugin_api import GROUP_RETARGETERS
        from fsglove_sdk.registry import load

        name = f"leap_{model.hand.value}" if robot == "auto" else robot
        return load(GROUP_RETARGETERS, "mink")(name, model=model)

    return make


def robot_factory(robot: str):
    """Hand model → ``RobotView`` for ``--robot`` (None for ``none``)."""
    make_retargeter = retargeter_factory(robot)
    if make_retargeter is None:
        return None

    def make(model):
        from fsglove_sdk.viewer.robot_view import RobotView

        return RobotView(make_retargeter(model), model)

    return make


def run(args: argparse.Namespace) -> int:
    from fsglove_sdk.calibration.profile import load_profile
    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.cli.stream_cmd import open_senders
    from fsglove_sdk.hand.resolve import load_hand_model
    from fsglove_sdk.registry import PluginError
    from fsglove_sdk.sources import open_source
    from fsglove_sdk.viewer.app import ViewerApp
    from fsglove_sdk.viewer.state import ViewerState

    if not args.fps > 0:
        raise CliError(f"--fps must be positive, got {args.fps}")
    if not 0 <= args.port <= 65535:
        raise CliError(f"--port {args.port} is outside 0..65535")
    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration must be > 0, got {args.duration}")
    try:
        profile = load_profile(args.profile) if args.profile else None
        source = open_source(args.source)
    except (PluginError, ValueError, OSError) as exc:
        raise CliError(str(exc)) from None
    state = ViewerState(lambda hand: load_hand_model(hand, mano_dir=args.mano_dir), profile, args.profile or "",
                        on_captured=source.calibration_captured)  # fmt: skip
    try:
        # The senders get the glove frames (IMU health) while calibrating and the hand once a profile exists.
        model = state.model(profile.hand) if profile is not None else None
        sinks = open_senders(args, model, profile.hand if profile is not None else None, robot=args.robot != "none",
                             options={"foxglove": {"mano_dir": args.mano_dir}}, command="view")  # fmt: skip
    except BaseException:
        source.close()
        raise
    app = ViewerApp(source, state, robot_factory(args.robot), args.host, args.port, args.fps, args.output, sinks,
                    retargeter_factory(args.robot) if sinks else None)  # fmt: skip
    try:
        try:
            app.start()
        except (PluginError, ValueError, OSError, RuntimeError) as exc:
            raise CliError(str(exc)) from None
        print(f"fsglove view: serving {app.url}  (Ctrl-C to stop)", flush=True)
        app.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
    return 0
