"""``aisle fuzz-bus``: publish hostile payloads on every key the services listen on.

The payloads and the keys come from :mod:`services.tools.hostile` (keys as each service
declares them in its ``bus_inputs``). Subscriptions get ``put``s; queryables get ``get``s
carrying the payload (replies are ignored). Before it starts the fuzzer asks
``@rpc/world_state`` for the real robot, worker and rack ids and the sim time, so that part
of the absurd messages aim at real robots and workers. Each service counts what it rejects
in its ServiceHealth beacon (``bus_rejected``, per reason in its log); the fuzzer prints one
JSON summary line of what it sent.

Only ever point it at a test site: it is a tool for finding crashes, not a load generator.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence

import zenoh

from services.common.bus import Bus, QoS, open_session, zenoh_config
from services.common.keys import Keys
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.settings import ServiceSettings
from services.tools.hostile import KINDS, HostilePayloads, Target, targets


def learn_world(bus: Bus, payloads: HostilePayloads, timeout: float = 2.0) -> bool:
    """Fill ``payloads``' real ids and sim time from ``@rpc/world_state``; False if unanswered."""
    replies = bus.query(bus.keys.rpc("world_state"), pb.WorldSnapshot, timeout=timeout)
    if not replies:
        return False
    snapshot: pb.WorldSnapshot = replies[0].message  # type: ignore[assignment]
    payloads.robots = [r.id for r in snapshot.robots.robots] or list(payloads.robots)
    payloads.humans = [h.id for h in snapshot.humans.humans] or list(payloads.humans)
    payloads.racks = [r.id for r in snapshot.racks] or list(payloads.racks)
    payloads.now_ms = int(snapshot.sim_ms)
    return True


def send(bus: Bus, target: Target, key: str, payload: bytes, encoding: str | None) -> None:
    """Put ``payload`` on ``key`` (a subscription) or ask ``key`` with it (a queryable)."""
    if not target.query:
        bus.put_raw(key, payload, encoding, QoS.COMMAND)
        return
    bus.session.get(
        key,
        lambda _reply: None,
        payload=payload,
        encoding=zenoh.Encoding(encoding) if encoding else None,
        timeout=1.0,
    )


def fuzz(
    bus: Bus,
    payloads: HostilePayloads,
    all_targets: Sequence[Target],
    duration_s: float,
    rate_hz: float,
    stopping: threading.Event | None = None,
) -> Counter[str]:
    """Send hostile payloads at ``rate_hz`` for ``duration_s``; returns the counts by kind.

    Every kind is sent to every target once first (in order), then targets and kinds are
    drawn at random. ``stopping`` ends it early.
    """
    sent: Counter[str] = Counter()
    started = time.monotonic()
    index = 0
    ordered = [(t, k) for t in all_targets for k in KINDS]
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    while time.monotonic() - started < duration_s:
        if stopping is not None and stopping.is_set():
            break
        if index < len(ordered):
            target, kind = ordered[index]
        else:
            target, kind = payloads.rng.choice(list(all_targets)), None
        key, payload, encoding, drawn = payloads.draw(target, kind)
        try:
            send(bus, target, key, payload, encoding)
            sent[drawn] += 1
        except zenoh.ZError:
            sent["send_errors"] += 1
        index += 1
        if period:
            time.sleep(max(0.0, started + index * period - time.monotonic()))
    return sent


def add_fuzz_parser(commands: argparse._SubParsersAction) -> None:
    """Add ``aisle fuzz-bus`` to the command parser."""
    from services.cli import SERVICES, add_bus_options

    parser = commands.add_parser(
        "fuzz-bus",
        help="publish hostile payloads on every key the services listen on (test sites only)",
        description=__doc__,
    )
    add_bus_options(parser)
    parser.add_argument("--duration", type=float, default=10.0, help="seconds (default 10)")
    parser.add_argument("--rate", type=float, default=200.0, help="payloads per second (200)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the payloads (default 0)")
    parser.add_argument(
        "--services", help=f"comma-separated services to fuzz (default: all of {list(SERVICES)})"
    )
    parser.add_argument(
        "--no-huge", action="store_true", help="leave out the 50 000-step plans (1 MB each)"
    )
    parser.set_defaults(func=run_fuzz)


def run_fuzz(args: argparse.Namespace) -> int:
    """Fuzz the bus as the options say; print a JSON summary; 0 when done, 1 without a router."""
    from services.cli import settings_from_args

    settings = settings_from_args(ServiceSettings, args)
    keys = Keys(settings.site)
    services = args.services.split(",") if args.services else None
    all_targets = targets(keys, services)
    session = open_session(zenoh_config(settings))
    try:
        bus = Bus(session, keys, name="fuzz")
        payloads = HostilePayloads(keys, seed=args.seed, huge=not args.no_huge)
        learned = learn_world(bus, payloads)
        sent = fuzz(bus, payloads, all_targets, args.duration, args.rate)
    finally:
        session.close()
    summary = {
        "targets": len(all_targets),
        "keys": sorted({t.key for t in all_targets}),
        "world_learned": learned,
        "sent": dict(sent),
    }
    print(json.dumps(summary), file=sys.stdout, flush=True)
    return 0
