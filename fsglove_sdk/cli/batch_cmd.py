"""``fsglove batch``: convert a whole archive of recordings, one task per recording and hand, on Ray or local processes.

Outputs go to ``--out``: ``<name>/<name>_<hand>.<format>`` per exporter, ``<name>_<hand>_<robot>.npz``
per robot, the manifest ``batch-manifest.json`` (what is done, with which input hash and
parameters, or why it failed), the QA table ``qa.csv`` (and/or ``qa.parquet``, ``--qa-format``) and ``summary.json``. Running it again
skips what is done and redoes what changed; failed tasks stay failed unless ``--retry-failed``.
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "batch",
        help="convert many recordings (exports, robot trajectories, QA table) on Ray or local processes, resumably",
        description="Convert every recording named by INPUTS (files, folders, globs or fsspec URLs such as "
        "file://, memory://, s3://) to the --to formats and --robot trajectories. Each hand of each recording "
        "is one task; outputs appear atomically; the manifest in --out makes re-runs resume.",
    )
    p.add_argument("inputs", nargs="*", help="recordings: .mcap files, folders (searched for *.mcap), globs or URLs")
    p.add_argument("--inputs-from", action="append", default=[], metavar="FILE",
                   help="a text file listing inputs, one a line ('#' comments); repeatable")  # fmt: skip
    p.add_argument("--to", default="", help="exporter plugins, comma separated: bvh,openvr,mcap,...")
    p.add_argument("--robot", default="", help="robot configs to retarget onto, comma separated (e.g. leap_right,leap_left); "
                   "each hand goes to the robots of its side")  # fmt: skip
    p.add_argument("--out", required=True, help="output folder (created; holds the manifest)")
    p.add_argument("--hands", default="right,left", help="hands to convert (default right,left)")
    p.add_argument("--engine", choices=("auto", "ray", "local"), default="auto",
                   help="ray (a local cluster, or --address), local processes, or auto: ray when installed")  # fmt: skip
    p.add_argument("--address", default=None, help="Ray cluster to use: auto or ray://HOST:PORT (default: start a local one)")
    p.add_argument("--workers", type=int, default=0,
                   help="worker processes (local engine / local Ray cluster; default: the CPUs here); with --address, "
                   "the most tasks in flight")  # fmt: skip
    p.add_argument("--qa-format", default="csv", help="QA table formats, comma separated: csv (qa.csv), parquet (qa.parquet, "
                   "needs pyarrow); default csv")  # fmt: skip
    p.add_argument("--retry-failed", action="store_true", help="run tasks that failed before again")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _names(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def run(args: argparse.Namespace) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from fsglove_sdk.batch.engine import EngineError, default_workers, make_engine
    from fsglove_sdk.batch.inputs import InputError, expand_inputs, read_list_file
    from fsglove_sdk.batch.manifest import ManifestError
    from fsglove_sdk.batch.qa import QA_FORMATS, parquet_available
    from fsglove_sdk.batch.runner import BatchBusy, run_batch
    from fsglove_sdk.cli.main import CliError, CommandFailed
    from fsglove_sdk.plugin_api import GROUP_EXPORTERS, GROUP_RETARGETERS
    from fsglove_sdk.registry import PluginError, load

    formats, robots, hands = _names(args.to), _names(args.robot), _names(args.hands)
    if not formats and not robots:
        raise CliError("nothing to make: give --to FORMATS and/or --robot ROBOTS")
    if bad := [h for h in hands if h not in ("right", "left")] or not hands:
        raise CliError(f"--hands: expected right and/or left, got {bad or args.hands!r}")
    qa_formats = _names(args.qa_format)
    if bad := [f for f in qa_formats if f not in QA_FORMATS] or not qa_formats:
        raise CliError(f"--qa-format: expected csv and/or parquet, got {bad or args.qa_format!r}")
    if "parquet" in qa_formats and not parquet_available():
        raise CliError("--qa-format parquet needs pyarrow: pip install 'fsglove-sdk[batch]'")
    if args.workers < 0:
        raise CliError(f"--workers must be ≥ 0, got {args.workers}")
    try:
        for fmt in formats:
            load(GROUP_EXPORTERS, fmt)
        if robots:
            load(GROUP_RETARGETERS, "mink")
        specs = list(args.inputs)
        for listing in args.inputs_from:
            specs += read_list_file(listing)
        if not specs:
            raise CliError("no inputs: give recordings, folders, globs or --inputs-from FILE")
        specs = expand_inputs(specs)  # a missing recording is named before a cluster starts
    except (PluginError, InputError) as exc:
        raise CliError(str(exc)) from None
    try:
        engine = make_engine(args.engine, args.workers or (0 if args.address else default_workers()), args.address)
    except EngineError as exc:
        raise CommandFailed(str(exc)) from None
    try:
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      disable=args.quiet) as bar:  # fmt: skip
            overall = bar.add_task(f"batch on {engine.name} ({engine.slots} slots)", total=None)

            def on_event(kind: str, info: dict) -> None:
                if kind == "total":
                    bar.update(overall, total=info["tasks"])
                    return
                bar.advance(overall)
                if info.get("skipped"):
                    return
                status = info["status"]
                note = f"{info.get('seconds', 0.0):.1f} s" if status == "done" else info.get("error", "")
                bar.console.print(f"{status:6} {info['key']}  {note}", markup=False, highlight=False)

            report = run_batch(specs, args.out, formats, robots, engine, hands, args.retry_failed, on_event, qa_formats)
    except (InputError, ManifestError, BatchBusy) as exc:
        raise CliError(str(exc)) from None
    finally:
        engine.close()
    s = report.summary
    print(f"{len(report.done)} done, {len(report.failed)} failed, {len(report.skipped)} skipped (already done or failed before) "
          f"in {report.wall_s:.1f} s; {s.get('hours', 0.0):.3f} h of recordings, {s.get('frames', 0)} frames; "
          f"QA in {', '.join(f'{args.out}/qa.{f}' for f in qa_formats)}")  # fmt: skip
    if report.failed:
        print(f"failed: {', '.join(report.failed)} (errors in {args.out}/batch-manifest.json; --retry-failed runs them again)")
        return 1
    return 0
