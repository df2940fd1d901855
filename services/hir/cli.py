"""aisle hir: human intention recognition. Detects when a worker leaves their path, estimates
where they are really heading (HMM motion validation over goals), and reports the likely
paths to the human-aware planner. --hir-mode shir runs the paper's simple baseline instead.
"""

from __future__ import annotations

import argparse

HELP = "run human intention recognition"
LIVE_ARGS: list[str] = []


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The intention recognition service's own options."""
    parser.add_argument("--layout", help="warehouse layout, the simulator's (default 'default')")
    parser.add_argument("--hir-mode", choices=["shir", "phir"], help="default phir")


def run(args: argparse.Namespace) -> int:
    """Run the intention recognition service with the given options."""
    from services.cli import settings_from_args
    from services.hir.service import HirSettings, run_hir

    return run_hir(settings_from_args(HirSettings, args))
