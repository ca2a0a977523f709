"""``fsglove profile show``: what a calibration profile holds and how good it was."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("profile", help="inspect calibration profiles")
    sub = p.add_subparsers(dest="profile_command", metavar="ACTION", required=True)
    show = sub.add_parser("show", help="print a profile's contents and residuals")
    show.add_argument("path")
    show.set_defaults(func=run_show)


def run_show(args: argparse.Namespace) -> int:
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from fsglove_sdk.calibration.profile import ProfileError, load_profile
    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.hand.model_data import JOINT_NAMES
    from fsglove_sdk.mounting import nominal_link_R_imu
    from fsglove_sdk.rotations import matrix_to_quat, quat_angle

    try:
        profile = load_profile(args.path)
    except ProfileError as exc:
        raise CliError(str(exc)) from None
    console = Console()
    console.print(
        f"[bold]{args.path}[/bold]: {profile.hand.value} hand, user {profile.user or '-'}, glove {profile.glove_id or '-'}, "
        f"model {profile.model_id or '-'}, created {profile.created or '-'}, SDK {profile.software_version}"
    )
    console.print("β = " + " ".join(f"{b:+.2f}" for b in profile.betas))
    res = profile.residuals
    holds = res.get("hold_residual_deg", {})
    hinge = res.get("hinge_residual_deg", [])
    mounting = np.rad2deg(quat_angle(matrix_to_quat(profile.link_R_imu), matrix_to_quat(nominal_link_R_imu(profile.hand))))
    table = Table(title="per-IMU calibration")
    for col in ("IMU", "link", "installation °", *[f"{n} res °" for n in holds], "hinge res °"):
        table.add_column(col, justify="right")
    for k in range(16):
        h = hinge[k] if k < len(hinge) else None
        table.add_row(str(k), JOINT_NAMES[k], f"{mounting[k]:.1f}", *[_deg(v[k]) for v in holds.values()], _deg(h))
    console.print(table)
    for key in ("heading_spread_deg", "pinch_gap_mm", "shape_fallback", "tracker_rotation_residual_deg", "tracker_pivot_residual_mm", "compute_ms"):
        if key in res:
            console.print(f"{key}: {res[key]}")
    return 0


def _deg(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"
