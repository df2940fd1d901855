"""The ``aisle plan`` tool command: one-shot MAPF benchmarking of the planner (argparse wiring).

:func:`add_plan_parser` adds the command to the ``aisle`` parser
(:func:`services.cli.build_parser`); the planner (:mod:`services.fleet.mapf`, numpy, scipy) is
imported only when the command runs, so ``aisle --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from services.common.errors import ConfigError

Subparsers = argparse._SubParsersAction  # what ArgumentParser.add_subparsers returns
ORDER_CHOICES = ("shortest", "longest", "scen")
"""The names of :data:`services.fleet.mapf.ORDERS` (not imported: that pulls in scipy)."""


def add_plan_parser(subparsers: Subparsers) -> None:
    """Add ``aisle plan --map M --scen S --agents N --out F [--time-limit S] [--order O]``."""
    parser = subparsers.add_parser(
        "plan",
        help="plan the first N agents of a MovingAI scenario (one-shot MAPF benchmark)",
        description=(
            "Plan the first N agents of a MovingAI .scen on its .map with prioritised SIPP "
            "(standard MAPF: 4-connected moves and waits, no vertex or swap conflicts, agents "
            "stay on their goals) and write the plans as JSON: {agents: [{id, planned, path: "
            "[[x, y, t_enter, t_exit], ...]}], runtime_s, sum_of_costs, lower_bound, planned, "
            "...}. x is the column and y the row as in the scen; the agent occupies the cell "
            "during [t_enter, t_exit) and the last cell's t_exit is null. Agents left "
            "unplanned get planned: false and an empty path. The exit status is 0 whenever "
            "the file is written, however many agents are planned."
        ),
    )
    parser.add_argument("--map", required=True, metavar="FILE.map", help="MovingAI map file")
    parser.add_argument("--scen", required=True, metavar="FILE.scen", help="MovingAI scen file")
    parser.add_argument(
        "--agents", required=True, type=int, metavar="N", help="plan the scen's first N agents"
    )
    parser.add_argument("--out", required=True, metavar="FILE.json", help="plans file to write")
    parser.add_argument(
        "--time-limit",
        type=float,
        default=60.0,
        metavar="S",
        help="wall-clock seconds for the instance; agents not planned by then are reported "
        "unplanned (%(default)s)",
    )
    parser.add_argument(
        "--order",
        choices=ORDER_CHOICES,
        default="shortest",
        help="initial priority order: shortest or longest BFS distance first, or scen file "
        "order (%(default)s); failed agents then move to the front and the instance is "
        "replanned",
    )
    parser.add_argument(
        "--no-restarts",
        dest="restarts",
        action="store_false",
        help="one prioritised pass only (no failed-first replanning)",
    )
    parser.set_defaults(func=_cmd_plan)


def _cmd_plan(args: argparse.Namespace) -> int:
    from services.fleet.mapf import plan_files

    if args.agents < 1:
        raise ConfigError(f"--agents must be >= 1, got {args.agents}")
    if args.time_limit <= 0:
        raise ConfigError(f"--time-limit must be > 0, got {args.time_limit}")
    result = plan_files(
        args.map,
        args.scen,
        args.agents,
        order=args.order,
        time_limit_s=args.time_limit,
        restarts=args.restarts,
    )
    doc = result.to_json()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, separators=(",", ":")) + "\n")
    timed_out = ", time limit reached" if result.timed_out else ""
    solved = result.planned == len(result.paths) and result.lower_bound > 0
    ratio = f" (ratio {result.sum_of_costs / result.lower_bound:.3f})" if solved else ""
    print(
        f"wrote {out}: planned {result.planned}/{len(result.paths)} agents in "
        f"{result.runtime_s:.2f} s ({result.passes} pass(es){timed_out}); sum of costs "
        f"{result.sum_of_costs}, lower bound {result.lower_bound}{ratio}"
    )
    return 0
