"""aisle sim: the warehouse world (robots, racks, stations, workers, safety, the judge).

Without --scenario the default scenario is generated from --seed (default layout, 20 robots,
one worker). --clock lockstep makes every cycle wait for every registered participant, so the
same seed gives the same run on any machine; with no participant it runs as fast as it can.
"""

from __future__ import annotations

import argparse

HELP = "run the warehouse simulator"
LIVE_ARGS = ["--clock", "realtime"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The simulator's own options."""
    parser.add_argument("--scenario", help="scenario JSON file (default: generated from --seed)")
    parser.add_argument("--layout", help="layout of a generated scenario (default: 'default')")
    parser.add_argument("--clock", choices=["lockstep", "realtime"], help="default: realtime")
    parser.add_argument("--speed", type=float, help="real-time clock: sim s per wall s (1, 10 ..)")
    parser.add_argument("--duration", dest="duration_s", type=float, help="sim seconds to run")
    parser.add_argument("--seed", type=int, help="seed of a generated scenario (default 0)")
    parser.add_argument("--robots", type=int, help="robots of a generated scenario (default 20)")
    parser.add_argument("--humans", type=int, help="workers of a generated scenario (default 1)")
    parser.add_argument("--period-ms", type=int, help="world step (default 100 = 10 Hz)")
    parser.add_argument(
        "--steps-per-tick",
        type=int,
        help="world steps per clock tick: the other services act every N steps (default 1)",
    )
    parser.add_argument("--record", help="write every cycle to this JSONL file")
    parser.add_argument(
        "--record-plans",
        action="store_true",
        default=None,
        help="also record every plan applied (large; to find out why robots met)",
    )
    parser.add_argument(
        "--human-plans", choices=["self", "hap"], help="who plans the workers (default self)"
    )
    parser.add_argument(
        "--late-stop-ms",
        type=int,
        help="a robot this late on its plan goes no further than the next node until it is "
        "planned again: its reservations have run out (default 800; 0: off)",
    )
    parser.add_argument(
        "--wait-for", help="comma-separated lockstep participants to wait for before starting"
    )


def run(args: argparse.Namespace) -> int:
    """Run the simulator with the given options."""
    from services.cli import settings_from_args
    from services.sim.service import SimSettings, run_sim

    extra = {}
    if args.wait_for:
        extra["wait_for"] = [p for p in args.wait_for.split(",") if p]
    return run_sim(settings_from_args(SimSettings, args, **extra))
