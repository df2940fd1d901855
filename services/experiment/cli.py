"""aisle experiment: the paper's NHIR / SHIR / PHIR comparison (Table I), end to end.

For each humans count, --runs job sets are generated from --seed and every mode runs on each
of them, in lockstep (so the same seed gives the same numbers), --parallel runs at a time over
one router. OUT gets scenarios/, records/, logs/, runs.jsonl, runs.csv, experiment.json, and
report.md with the table beside the paper's and the figures (*.png).
``aisle experiment-report --out OUT`` rebuilds the report from OUT/runs.jsonl.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from services.common.errors import ConfigError

HELP = "run the NHIR / SHIR / PHIR experiment (the paper's Table I) and report it"
REPORT_HELP = "rebuild an experiment's report.md and figures from its runs.jsonl"

Subparsers = argparse._SubParsersAction  # what ArgumentParser.add_subparsers returns


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in text.split(",") if part)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``aisle experiment``."""
    parser.add_argument(
        "--modes",
        default="nhir,shir,phir",
        help="comma-separated modes (%(default)s; also ours, each reported against PHIR: "
        "phir-near, PHIR interrupting only the robots near the worker; phir-partial, PHIR "
        "planning the worker around the robots that cannot evade; phir-near-partial, both)",
    )
    parser.add_argument(
        "--humans", type=_int_list, default=(1, 3), help="comma-separated worker counts (1,3)"
    )
    parser.add_argument("--runs", type=int, default=10, help="job sets per worker count (10)")
    parser.add_argument(
        "--duration", type=float, default=750.0, help="sim seconds per run (%(default)s)"
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed of the job sets (0)")
    parser.add_argument("--robots", type=int, default=20, help="robots (%(default)s)")
    parser.add_argument(
        "--parallel",
        type=int,
        default=4,
        help="runs at a time (%(default)s: lockstep runs mostly wait on their handshakes, "
        "so even on 2 cores 4 at a time is faster than 2)",
    )
    parser.add_argument("--layout", default="default", help="layout file or name (%(default)s)")
    parser.add_argument(
        "--run-timeout",
        type=float,
        help="wall seconds after which a run fails (default 600 + 4 x duration)",
    )
    parser.add_argument(
        "--stall-timeout",
        type=float,
        default=180.0,
        help="a run whose record does not grow for this many wall seconds fails (%(default)s)",
    )
    parser.add_argument(
        "--steps-per-tick",
        type=int,
        default=2,
        help="world steps (100 ms) per clock tick: the services act every N steps "
        "(%(default)s: 5 Hz control over 10 Hz physics; 1: 10 Hz, about 1.3 x the CPU)",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for the results")


def run(args: argparse.Namespace) -> int:
    """Run the experiment and write its report; 1 if any run failed."""
    from services.experiment.report import write_report
    from services.experiment.runner import ExperimentConfig, run_experiment

    modes = tuple(m for m in args.modes.split(",") if m)
    config = ExperimentConfig(
        out=Path(args.out),
        modes=modes,
        humans=args.humans,
        runs=args.runs,
        duration_s=args.duration,
        seed=args.seed,
        robots=args.robots,
        parallel=args.parallel,
        layout=args.layout,
        run_timeout_s=args.run_timeout,
        stall_timeout_s=args.stall_timeout,
        steps_per_tick=args.steps_per_tick,
    )
    rows = run_experiment(config)
    print(f"wrote {write_report(config.out)}")
    failed = [r["site"] for r in rows if r["status"] != "ok"]
    if failed:
        print(f"{len(failed)} run(s) failed: {', '.join(failed)}")
    return 1 if failed else 0


def add_report_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``aisle experiment-report``."""
    parser.add_argument("--out", required=True, metavar="DIR", help="the experiment's folder")
    parser.add_argument(
        "--remeasure",
        action="store_true",
        help="measure every run again from its record first (rewrites runs.jsonl and .csv)",
    )


def run_report(args: argparse.Namespace) -> int:
    """Rebuild OUT/report.md and OUT/*.png from OUT/runs.jsonl (re-measured with
    ``--remeasure``)."""
    from services.experiment.report import write_report
    from services.experiment.runner import remeasure_runs

    if not (Path(args.out) / "runs.jsonl").is_file():
        raise ConfigError(f"experiment-report: no {Path(args.out) / 'runs.jsonl'}")
    if args.remeasure:
        print(f"measured {remeasure_runs(Path(args.out))} runs again from their records")
    print(f"wrote {write_report(Path(args.out))}")
    return 0


def add_parsers(subparsers: Subparsers) -> None:
    """Add ``aisle experiment`` and ``aisle experiment-report`` to the ``aisle`` parser."""
    experiment = subparsers.add_parser("experiment", help=HELP, description=__doc__)
    add_arguments(experiment)
    experiment.set_defaults(func=run)
    report = subparsers.add_parser("experiment-report", help=REPORT_HELP, description=REPORT_HELP)
    add_report_arguments(report)
    report.set_defaults(func=run_report)
