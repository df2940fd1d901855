"""aisle hap: the human-aware planner. Workers take precedence: it plans their paths, makes
the robots yield (through the fleet manager), and reacts to intention recognition reports.

--hir-mode nhir ignores HIR (robots react only through their safety stop); shir and phir use
the simple and the proposed HIR. Run the simulator with --human-plans hap so that workers
wait for this planner's instructions.
"""

from __future__ import annotations

import argparse

HELP = "run the human-aware planner"
LIVE_ARGS: list[str] = []


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The human-aware planner's own options."""
    parser.add_argument("--layout", help="warehouse layout, the simulator's (default 'default')")
    parser.add_argument("--hir-mode", choices=["nhir", "shir", "phir"], help="default phir")
    parser.add_argument(
        "--interrupt",
        choices=["all", "near", "local"],
        help="default all (the paper); near: robots within 8 m of the worker or their path; "
        "local: within 8 m of the worker",
    )
    parser.add_argument(
        "--evasion",
        choices=["all", "partial"],
        help="default all (the paper); partial: plan the worker around the robots that "
        "cannot move out of the way",
    )
    parser.add_argument(
        "--fleet-timeout",
        dest="fleet_timeout_s",
        type=float,
        help="seconds to wait for the fleet manager's reply (default 10)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the human-aware planner with the given options."""
    from services.cli import settings_from_args
    from services.hap.service import HapSettings, run_hap

    return run_hap(settings_from_args(HapSettings, args))
