"""``aisle health``: is the router there, and is a service alive? For container healthchecks.

``aisle health`` opens a client session to the router (with the same credentials and
``AISLE_*`` settings as the services) and exits 0 once it connects, 1 when it cannot within
``--timeout``. ``aisle health fleet`` also asks for the fleet manager's liveliness token
``alive/fleet/<instance>`` (the instance defaults to this host's name, so inside a container
it checks that container's own service; ``--any`` accepts any instance).
"""

from __future__ import annotations

import argparse
import json
import sys


def add_health_parser(commands: argparse._SubParsersAction) -> None:
    """Add ``aisle health`` to the command parser."""
    from services.cli import add_bus_options

    parser = commands.add_parser(
        "health",
        help="exit 0 if the router answers (and SERVICE's liveliness token is there), else 1",
        description=__doc__,
    )
    add_bus_options(parser)
    parser.add_argument("service", nargs="?", help="service whose liveliness token must exist")
    parser.add_argument("--any", action="store_true", help="any instance of SERVICE will do")
    parser.add_argument(
        "--timeout", type=float, default=5.0, help="seconds to connect and ask (default 5)"
    )
    parser.set_defaults(func=run_health)


def run_health(args: argparse.Namespace) -> int:
    """Check the router (and a service's token); print one line; 0 healthy, 1 not."""
    import zenoh

    from services.cli import settings_from_args
    from services.common.bus import zenoh_config
    from services.common.keys import Keys
    from services.common.settings import ServiceSettings

    # Always a plain client that listens nowhere, whatever the container's variables say
    # (the router's container names its router configuration in AISLE_ZENOH_CONFIG_FILE).
    settings = settings_from_args(ServiceSettings, args, mode="client", listen=[])
    settings = settings.model_copy(update={"zenoh_config_file": None})
    conf = zenoh_config(settings)
    conf.insert_json5("connect/timeout_ms", json.dumps(int(args.timeout * 1000)))
    conf.insert_json5("connect/exit_on_failure", "true")
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(f"unhealthy: no router at {','.join(settings.connect)}: {exc}", file=sys.stderr)
        return 1
    try:
        if not args.service:
            print(f"healthy: router at {','.join(settings.connect)} answers")
            return 0
        instance = "*" if args.any else settings.instance
        key = Keys(settings.site).alive(args.service, instance)
        replies = session.liveliness().get(key, timeout=args.timeout)
        alive = [str(r.ok.key_expr) for r in replies if r.ok is not None]
        if alive:
            print(f"healthy: {', '.join(alive)}")
            return 0
        print(f"unhealthy: no liveliness token on {key}", file=sys.stderr)
        return 1
    finally:
        session.close()
