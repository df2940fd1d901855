"""The ``aisle hir-eval`` and ``aisle hir-convert`` tool commands (argparse wiring, handlers).

:func:`add_hir_eval_parser` and :func:`add_hir_convert_parser` add the commands to the ``aisle``
parser (:func:`services.cli.build_parser`). numpy, scipy, matplotlib and the HIR modules are
imported only when a command runs, so ``aisle --help`` stays fast.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from services.common.errors import ConfigError

Subparsers = argparse._SubParsersAction  # what ArgumentParser.add_subparsers returns

CONVERT_CHOICES = ("thor-magni", "eth", "zara01", "zara02")
"""Data sets ``aisle hir-convert`` knows (kept in step with ``services.hir.datasets``)."""


def add_hir_eval_parser(subparsers: Subparsers) -> None:
    """Add ``aisle hir-eval --tracks T --goals G [--obstacles MAP] --out DIR``."""
    parser = subparsers.add_parser(
        "hir-eval",
        help="score goal prediction (HMM HIR and baselines) on walking data",
        description=(
            "Split tracks into goal-directed segments, feed every predictor the first "
            "fraction 0.1..0.9 of each segment and write DIR/results.json and DIR/results.png "
            "(top-1 accuracy, NLL and commit share with 95% bootstrap CIs). Formats: tracks "
            "CSV 't,person,x,y[,run]' (s, m), goals CSV 'goal,x,y', obstacles in the text "
            "grid format of services/hir/datasets.py. Parameters are tuned on training folds "
            "only (leave-one-run-out, or time blocks without runs)."
        ),
    )
    parser.add_argument("--tracks", required=True, metavar="CSV", help="tracks CSV")
    parser.add_argument("--goals", required=True, metavar="CSV", help="goals CSV")
    parser.add_argument("--obstacles", metavar="MAP", help="occupancy grid (text format)")
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for the results")
    parser.add_argument(
        "--goal-radius",
        type=float,
        default=1.0,
        help="arriving within this distance of a goal ends a segment (m, %(default)s)",
    )
    parser.add_argument(
        "--end-radius",
        type=float,
        help="a track ending within this distance of a goal counts as reaching it "
        "(m, default: the goal radius)",
    )
    parser.add_argument(
        "--min-points", type=int, default=8, help="shortest segment, points (%(default)s)"
    )
    parser.add_argument(
        "--min-length", type=float, default=3.0, help="shortest segment, m walked (%(default)s)"
    )
    parser.add_argument(
        "--cell-size", type=float, default=0.5, help="open-space grid cell, m (%(default)s)"
    )
    parser.add_argument(
        "--folds", type=int, default=5, help="time blocks when there are no runs (%(default)s)"
    )
    parser.add_argument(
        "--bootstrap", type=int, default=1000, help="bootstrap resamples (%(default)s)"
    )
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed (%(default)s)")
    parser.add_argument("--title", help="figure title (default: the tracks folder name)")
    parser.set_defaults(func=_cmd_hir_eval)


def add_hir_convert_parser(subparsers: Subparsers) -> None:
    """Add ``aisle hir-convert thor-magni|eth|zara01|zara02 --out DIR``."""
    parser = subparsers.add_parser(
        "hir-convert",
        help="convert THÖR-MAGNI or ETH/UCY walking data to hir-eval's CSV files",
        description=(
            "Write DIR/tracks.csv and DIR/goals.csv (and DIR/obstacles.txt for eth) from the "
            "external data sets (see data/README.md and services/hir/datasets.py)."
        ),
    )
    parser.add_argument("dataset", choices=CONVERT_CHOICES)
    parser.add_argument("--out", required=True, metavar="DIR", help="folder to write")
    parser.add_argument(
        "--data", help="external data root (default: services.hir.datasets.DATA_ROOT)"
    )
    parser.set_defaults(func=_cmd_hir_convert)


def _cmd_hir_eval(args: argparse.Namespace) -> int:
    from services.hir.datasets import read_goals, read_occupancy, read_tracks
    from services.hir.evaluation import EvalConfig, evaluate, write_results

    if args.goal_radius <= 0 or args.cell_size <= 0 or args.bootstrap < 1 or args.folds < 2:
        raise ConfigError(
            "hir-eval: need --goal-radius > 0, --cell-size > 0, --bootstrap >= 1, --folds >= 2"
        )
    config = EvalConfig(
        goal_radius=args.goal_radius,
        end_radius=args.end_radius,
        min_points=args.min_points,
        min_length_m=args.min_length,
        cell_size=args.cell_size,
        folds=args.folds,
        bootstrap=args.bootstrap,
        seed=args.seed,
    )
    obstacles = read_occupancy(args.obstacles) if args.obstacles else None
    try:
        results = evaluate(read_tracks(args.tracks), read_goals(args.goals), obstacles, config)
    except ValueError as exc:
        raise ConfigError(f"hir-eval: {exc}") from None
    title = args.title or Path(args.tracks).resolve().parent.name
    json_path, png_path = write_results(results, args.out, title)
    print(
        f"{results['segments']} segments, {results['split']['kind']}, "
        f"{results['map']['kind']} ({results['map']['nodes']} nodes); "
        f"{results['runtime_s']} s"
    )
    shown = ("0.3", "0.5", "0.9")
    print(f"{'predictor':<10} " + "  ".join(f"acc@{p}  nll@{p}" for p in shown))
    for name, per_phi in results["estimators"].items():
        cells = "  ".join(f"{per_phi[p]['accuracy']:7.3f} {per_phi[p]['nll']:7.3f}" for p in shown)
        print(f"{name:<10} {cells}")
    print(f"wrote {json_path} and {png_path}")
    return 0


def _cmd_hir_convert(args: argparse.Namespace) -> int:
    from services.hir.datasets import DATA_ROOT, convert, save_dataset

    dataset = convert(args.dataset, args.data or DATA_ROOT)
    for note in dataset.notes:
        print(note)
    for path in save_dataset(dataset, args.out):
        print(f"wrote {path}")
    return 0
