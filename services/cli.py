"""The ``aisle`` command line: the local stack, the router, each service and the tools.

``aisle --help`` lists the commands; every command has its own ``--help``. Options override
``AISLE_*`` environment variables, which override the defaults (see
:mod:`services.common.settings`).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from pydantic import ValidationError

from services.common.errors import AisleError
from services.common.settings import DEFAULT_ROUTER, RouterSettings, ServiceSettings

# Services aisle can run: name -> module with add_arguments(parser) and run(args) -> int.
# `aisle up` starts every one of them, in this order, after the router.
SERVICES: dict[str, str] = {
    "sim": "services.sim.cli",
    "fleet": "services.fleet.cli",
    "hap": "services.hap.cli",
    "hir": "services.hir.cli",
    "gateway": "services.gateway.cli",
}


def add_bus_options(parser: argparse.ArgumentParser) -> None:
    """The options every bus-connected command takes."""
    group = parser.add_argument_group("bus")
    group.add_argument("--site", help="site key chunk: aisle/@v1/<site>/... (AISLE_SITE)")
    group.add_argument(
        "--connect",
        help=f"comma-separated zenoh endpoints to connect to (default {DEFAULT_ROUTER})",
    )
    group.add_argument("--listen", help="comma-separated zenoh endpoints to listen on")
    group.add_argument("--mode", choices=["client", "peer", "router"], help="zenoh session mode")
    group.add_argument("--instance", help="instance name for liveliness and health keys")
    group.add_argument("--user", help="zenoh usrpwd user (AISLE_USER)")
    group.add_argument("--password", help="zenoh usrpwd password (AISLE_PASSWORD)")
    group.add_argument("--log-level", choices=["DEBUG", "INFO", "WARNING", "ERROR"], type=str.upper)
    group.add_argument("--log-format", choices=["text", "json"])


S = TypeVar("S", bound=ServiceSettings)


def settings_from_args(settings_type: type[S], args: argparse.Namespace, **extra: Any) -> S:
    """Build ``settings_type`` from the environment, overridden by the options given."""
    given = {
        name: value
        for name, value in vars(args).items()
        if value is not None and name in settings_type.model_fields
    }
    given.update({k: v for k, v in extra.items() if v is not None})
    try:
        return settings_type(**given)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in exc.errors()
        )
        raise SystemExit(f"aisle: invalid settings: {problems}") from None


def _cmd_router(args: argparse.Namespace) -> int:
    from services.router import run_router

    run_router(settings_from_args(RouterSettings, args))
    return 0


def _cmd_up(args: argparse.Namespace) -> int:
    from services.up import python_child, supervise

    wanted = list(SERVICES) if args.services is None else args.services.split(",")
    unknown = [s for s in wanted if s not in SERVICES]
    if unknown:
        raise SystemExit(f"aisle up: unknown service(s) {unknown}; known: {list(SERVICES)}")
    common = ["--site", args.site, "--connect", args.listen]
    if args.log_level:
        common += ["--log-level", args.log_level]
    router = python_child("router", "router", "--listen", args.listen, *common[:2])
    services = []
    for name in wanted:
        module = importlib.import_module(SERVICES[name])
        live_args: list[str] = list(getattr(module, "LIVE_ARGS", []))
        if name == "sim" and "hap" in wanted:
            live_args += ["--human-plans", "hap"]  # workers follow the human-aware planner
        services.append(python_child(name, name, *common, *live_args))
    lines = [
        f"aisle up: router on {args.listen}, site '{args.site}'; every key is under "
        f"aisle/@v1/{args.site}/ (world state: aisle/@v1/{args.site}/@rpc/world_state)"
    ]
    if not services:
        lines.append("aisle up: no services are built yet; only the router runs")
    if "gateway" in wanted:
        lines.append("aisle up: dashboard and REST API on http://127.0.0.1:8000 (docs at /docs)")
    return supervise(router, services, banner="\n".join(lines))


def _cmd_layout_show(args: argparse.Namespace) -> int:
    from services.common.layout import load_layout
    from services.common.render import render_layout

    layout = load_layout(args.layout)
    if args.png:
        render_layout(layout, args.png)
        print(f"wrote {args.png}")
    print(_layout_summary(layout))
    return 0


def _cmd_layout_validate(args: argparse.Namespace) -> int:
    from services.common.layout import load_layout

    print(f"{args.layout}: valid\n{_layout_summary(load_layout(args.layout))}")
    return 0


def _cmd_layout_import(args: argparse.Namespace) -> int:
    from services.common.importers import import_lorr, import_movingai
    from services.common.layout import save_layout

    importer = import_movingai if args.format == "movingai" else import_lorr
    layout = importer(args.map)
    save_layout(layout, args.out)
    print(f"wrote {args.out}\n{_layout_summary(layout)}")
    return 0


def _layout_summary(layout: Any) -> str:
    return (
        f"layout '{layout.name}': {len(layout.nodes)} nodes, {len(layout.lanes)} lanes, "
        f"{len(layout.racks)} racks, {len(layout.stations)} stations, "
        f"{len(layout.chargers)} chargers, human graph {len(layout.human_nodes)} nodes / "
        f"{len(layout.human_edges)} edges, {len(layout.human_goals)} human goals"
    )


def build_parser() -> argparse.ArgumentParser:
    """The full ``aisle`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="aisle",
        description="aisle: human-aware fleet management for robotized warehouses.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    up = commands.add_parser(
        "up", help="run the router and every service locally (what `make run` runs)"
    )
    up.add_argument(
        "--listen", default=DEFAULT_ROUTER, help="router endpoint (default %(default)s)"
    )
    up.add_argument("--site", default="local", help="site key chunk (default %(default)s)")
    up.add_argument(
        "--services", help=f"comma-separated subset to run (default: all of {list(SERVICES)})"
    )
    up.add_argument("--log-level", choices=["DEBUG", "INFO", "WARNING", "ERROR"], type=str.upper)
    up.set_defaults(func=_cmd_up)

    router = commands.add_parser("router", help="run a zenoh router (listen tcp/127.0.0.1:7447)")
    add_bus_options(router)
    router.add_argument("--credentials-file", help="usrpwd dictionary: lines 'user:password'")
    router.set_defaults(func=_cmd_router)

    for name, module_name in SERVICES.items():
        module = importlib.import_module(module_name)
        sub = commands.add_parser(name, help=module.HELP, description=module.__doc__)
        add_bus_options(sub)
        module.add_arguments(sub)
        sub.set_defaults(func=module.run)

    layout = commands.add_parser("layout", help="show, validate and import warehouse layouts")
    layout_cmds = layout.add_subparsers(dest="layout_command", metavar="ACTION", required=True)
    show = layout_cmds.add_parser("show", help="summarise a layout and draw it as a PNG")
    show.add_argument("layout", help="layout JSON file, or 'default'")
    show.add_argument("--png", help="write a picture of the layout to this PNG file")
    show.set_defaults(func=_cmd_layout_show)
    validate = layout_cmds.add_parser("validate", help="check a layout file and report errors")
    validate.add_argument("layout", help="layout JSON file, or 'default'")
    validate.set_defaults(func=_cmd_layout_validate)
    imp = layout_cmds.add_parser("import", help="convert a MovingAI or LoRR map to a layout")
    imp.add_argument("format", choices=["movingai", "lorr"])
    imp.add_argument("map", help="the .map file")
    imp.add_argument("--out", required=True, help="layout JSON file to write")
    imp.set_defaults(func=_cmd_layout_import)
    from services.sim.tools_cli import add_replay_parser, add_scenario_parser

    add_replay_parser(commands)
    add_scenario_parser(commands)
    from services.fleet.mapf_cli import add_plan_parser

    add_plan_parser(commands)
    from services.hir.eval_cli import add_hir_convert_parser, add_hir_eval_parser

    add_hir_eval_parser(commands)
    add_hir_convert_parser(commands)
    from services.experiment.cli import add_parsers as add_experiment_parsers

    add_experiment_parsers(commands)
    from services.health_cli import add_health_parser

    add_health_parser(commands)
    from services.tools.fuzz_bus import add_fuzz_parser

    add_fuzz_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``aisle`` console script."""
    args = build_parser().parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except AisleError as exc:
        print(f"aisle: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
