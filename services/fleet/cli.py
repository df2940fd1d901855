"""aisle fleet: orders become robot jobs; every robot is planned on one reservation table.

A CARP-style route planner (A* over free time windows of nodes and lanes, physical and
conflicting timelines, safety regions) plans each robot against the others. The service
takes part in the simulator's clock, so it works in real time and in lockstep alike.
"""

from __future__ import annotations

import argparse

HELP = "run the fleet manager (orders, jobs, route planning)"
LIVE_ARGS: list[str] = []


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The fleet manager's own options."""
    parser.add_argument("--layout", help="warehouse layout, the simulator's (default 'default')")
    parser.add_argument(
        "--cycle-budget-ms",
        type=float,
        help="real time: wall time per cycle before the rest waits for the next (default 250; "
        "0: none)",
    )
    parser.add_argument(
        "--plan-ack-ms",
        type=int,
        help="real time: sim ms a stopped robot may take to report its new plan (default 2000)",
    )
    parser.add_argument(
        "--commit-ms",
        type=int,
        help="real time: sim ms of its current plan a robot planned again keeps, for the new "
        "plan to reach it (default 1000; 0: none)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the fleet manager with the given options."""
    from services.cli import settings_from_args
    from services.fleet.service import FleetSettings, run_fleet

    return run_fleet(settings_from_args(FleetSettings, args))
