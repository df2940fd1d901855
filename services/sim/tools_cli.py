"""The ``aisle replay`` and ``aisle scenario`` tool commands (argparse wiring and handlers).

:func:`add_replay_parser` and :func:`add_scenario_parser` add the commands to the ``aisle``
parser (:func:`services.cli.build_parser`). numpy, matplotlib and the simulator modules are
imported only when a command runs, so ``aisle --help`` stays fast.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from services.common.errors import ConfigError

if TYPE_CHECKING:
    from services.common.layout import Layout
    from services.sim.scenario import Scenario

Subparsers = argparse._SubParsersAction  # what ArgumentParser.add_subparsers returns


def add_replay_parser(subparsers: Subparsers) -> None:
    """Add ``aisle replay RUN.jsonl [--png OUT] [--gif OUT] [--from S] [--to S]``."""
    replay = subparsers.add_parser(
        "replay",
        help="summarise a run recorded with `aisle sim --record` and draw it (PNG, GIF)",
        description=(
            "Print a recorded run's duration and counters and draw it over the warehouse: "
            "--png a figure of every trajectory, deviation, encounter and collision with the "
            "cumulative counts over time; --gif an animation. Give at least one of them."
        ),
    )
    replay.add_argument("record", metavar="RUN.jsonl", help="the record file")
    replay.add_argument("--png", metavar="OUT", help="write the trajectory figure to this PNG")
    replay.add_argument("--gif", metavar="OUT", help="write an animation to this GIF")
    replay.add_argument("--from", dest="t_from", type=float, metavar="S", help="from sim second")
    replay.add_argument("--to", dest="t_to", type=float, metavar="S", help="to sim second")
    replay.add_argument(
        "--layout", help="layout file or shipped name (default: the one the record names)"
    )
    replay.add_argument(
        "--speed", type=float, default=10.0, help="GIF: sim seconds per second (%(default)s)"
    )
    replay.add_argument("--fps", type=int, default=10, help="GIF: frames per second (%(default)s)")
    replay.add_argument(
        "--max-frames",
        type=int,
        default=400,
        help="GIF: at most this many frames; longer runs play faster (%(default)s)",
    )
    replay.set_defaults(func=_cmd_replay)


def add_scenario_parser(subparsers: Subparsers) -> None:
    """Add ``aisle scenario generate | validate | show``."""
    scenario = subparsers.add_parser(
        "scenario", help="generate, validate and show scenario files (docs/scenario-format.md)"
    )
    actions = scenario.add_subparsers(dest="scenario_command", metavar="ACTION", required=True)
    gen = actions.add_parser(
        "generate",
        help="write scenarios drawn from a seed",
        description=(
            "Write the scenario `aisle sim --seed S` would generate. With --count N > 1, PATH "
            "is a folder and gets N scenarios with unique job sets (seeds S*1000 + i, "
            "i = 0..N-1) named job-set-01.json .. job-set-N.json (zero-padded to N's width)."
        ),
    )
    gen.add_argument("--seed", type=int, required=True, help="seed (base seed with --count)")
    gen.add_argument("--robots", type=int, default=20, help="robots (%(default)s)")
    gen.add_argument("--humans", type=int, default=1, help="human workers (%(default)s)")
    gen.add_argument("--duration", type=float, default=750.0, help="sim seconds (%(default)s)")
    gen.add_argument("--layout", default="default", help="layout file or name (%(default)s)")
    gen.add_argument("--count", type=int, default=1, help="number of job sets (%(default)s)")
    gen.add_argument("--out", required=True, metavar="PATH", help="file, or folder with --count")
    gen.set_defaults(func=_cmd_scenario_generate)
    validate = actions.add_parser("validate", help="check a scenario file against its layout")
    validate.add_argument("file", help="scenario JSON file")
    validate.set_defaults(func=_cmd_scenario_validate)
    show = actions.add_parser(
        "show", help="summarise a scenario: robots, orders, humans, assignments, deviations"
    )
    show.add_argument("file", help="scenario JSON file")
    show.set_defaults(func=_cmd_scenario_show)


# ---------------------------------------------------------------------------------- replay


def _cmd_replay(args: argparse.Namespace) -> int:
    from services.common.layout import LayoutError, load_layout
    from services.sim.replay import load_record, render_replay_gif, render_replay_png

    if not (args.png or args.gif):
        raise ConfigError("replay: give --png OUT and/or --gif OUT")
    if args.fps <= 0 or args.speed <= 0 or args.max_frames < 1:
        raise ConfigError("replay: --fps, --speed and --max-frames must be positive")
    record = load_record(args.record)
    print(record.summary())
    ref = args.layout or str(record.header.get("layout", "default"))
    try:
        layout = load_layout(ref)
    except LayoutError as exc:
        raise LayoutError(f"{exc} (pass --layout to use another layout)") from exc
    window = {"t_from": args.t_from, "t_to": args.t_to}
    if args.png:
        print(f"wrote {render_replay_png(record, layout, args.png, **window)}")
    if args.gif:
        out = render_replay_gif(
            record,
            layout,
            args.gif,
            fps=args.fps,
            speed=args.speed,
            max_frames=args.max_frames,
            **window,
        )
        print(f"wrote {out}")
    return 0


# -------------------------------------------------------------------------------- scenario


def _cmd_scenario_generate(args: argparse.Namespace) -> int:
    from services.common.layout import load_layout
    from services.sim.scenario import (
        generate_job_sets,
        generate_scenario,
        save_scenario,
        validate_scenario,
    )

    if args.count < 1 or args.robots < 0 or args.humans < 0 or args.duration <= 0:
        raise ConfigError(
            "scenario generate: need --count >= 1, --robots and --humans >= 0, --duration > 0"
        )
    layout = load_layout(args.layout)
    options = {
        "robots": args.robots,
        "humans": args.humans,
        "duration_s": args.duration,
        # as many assignments as `aisle sim` gives a generated scenario of this length
        "assignments_per_human": max(30, int(args.duration / 20)),
        "layout_ref": args.layout,
    }
    out = Path(args.out)
    if args.count == 1:
        if out.is_dir():
            raise ConfigError(f"scenario generate: {out} is a folder; --out names the file")
        scenarios = [(out, generate_scenario(layout, args.seed, **options))]
    else:
        width = len(str(args.count))
        job_sets = generate_job_sets(layout, args.seed, args.count, **options)
        scenarios = [(out / f"job-set-{i:0{width}d}.json", s) for i, s in enumerate(job_sets, 1)]
    for path, scenario in scenarios:
        validate_scenario(scenario, layout)
        path.parent.mkdir(parents=True, exist_ok=True)
        save_scenario(scenario, path)
        print(f"wrote {path}: {_counts(scenario)}")
    return 0


def _cmd_scenario_validate(args: argparse.Namespace) -> int:
    from services.sim.scenario import load_scenario

    scenario, layout = load_scenario(args.file)
    print(f"{args.file}: valid\n{_headline(scenario, layout)}\n{_counts(scenario)}")
    return 0


def _cmd_scenario_show(args: argparse.Namespace) -> int:
    from services.sim.scenario import load_scenario

    scenario, layout = load_scenario(args.file)
    print(_details(scenario, layout))
    return 0


def _headline(scenario: Scenario, layout: Layout) -> str:
    return (
        f"scenario '{scenario.name}' (seed {scenario.seed}) on layout '{layout.name}' "
        f"({scenario.layout}): {scenario.duration_s:g} s"
    )


def _counts(scenario: Scenario) -> str:
    assignments = sum(len(h.assignments) for h in scenario.humans)
    return (
        f"robots {len(scenario.robots)}, orders {len(scenario.orders)}, "
        f"humans {len(scenario.humans)}, assignments {assignments}, "
        f"deviations {len(scenario.deviations)}"
    )


def _details(scenario: Scenario, layout: Layout) -> str:
    """Every part of a scenario, a line or a few each."""
    lines = [_headline(scenario, layout), _counts(scenario)]
    starts = ", ".join(f"{r.id}@{r.node}" for r in scenario.robots)
    lines.append(f"robots ({len(scenario.robots)}): {starts or 'none'}")
    orders = scenario.orders
    if orders:
        times = sorted(o.at_s for o in orders)
        by_sku = sum(1 for o in orders if o.sku)
        mean = (times[-1] - times[0]) / (len(times) - 1) if len(times) > 1 else 0.0
        lines.append(
            f"orders ({len(orders)}): {len(orders) - by_sku} for a rack, {by_sku} for a SKU; "
            f"at {times[0]:.1f}-{times[-1]:.1f} s, one every {mean:.1f} s on average"
        )
    else:
        lines.append("orders: none")
    lines.append(f"humans ({len(scenario.humans)}):")
    for human in scenario.humans:
        picks = sum(1 for a in human.assignments if a.kind == "pick")
        dwell = [a.dwell_s for a in human.assignments]
        span = f", dwell {min(dwell):g}-{max(dwell):g} s (total {sum(dwell):g} s)" if dwell else ""
        lines.append(
            f"  {human.id}: starts at {human.start}, {len(human.assignments)} assignments "
            f"({picks} pick, {len(human.assignments) - picks} maintenance){span}"
        )
    lines.append(f"deviations ({len(scenario.deviations)}):")
    for d in scenario.deviations:
        change = (
            f", after {d.change_after_s:g} s changes mind for {d.targets[1]}"
            if len(d.targets) > 1
            else ""
        )
        lines.append(
            f"  {d.at_s:7g} s  {d.human} -> {d.targets[0]}{change} (lingers {d.linger_s:g} s)"
        )
    if scenario.meta:
        lines.append(f"meta: {scenario.meta}")
    return "\n".join(lines)
