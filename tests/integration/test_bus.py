"""A real router and real processes on 127.0.0.1 exchanging typed messages."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import pytest

from services.common.bus import Bus, Inbox, Received, open_session, zenoh_config
from services.common.keys import Keys
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.settings import ServiceSettings
from tests.conftest import spawn, stop
from tests.integration.jsonlines import parse

pytestmark = pytest.mark.integration


def peer(role: str, router: str, site: str, *extra: str):
    return spawn(
        [
            sys.executable,
            "-m",
            "tests.integration.peer",
            role,
            "--connect",
            router,
            "--site",
            site,
            *extra,
        ]
    )


def read_json_lines(proc, until, timeout: float = 20.0) -> list[dict]:
    """Read the JSON lines ``proc`` prints until ``until(line)`` holds.

    Log lines (not JSON) are kept in ``proc.log_lines``.
    """
    lines: list[dict] = []
    if not hasattr(proc, "log_lines"):
        proc.log_lines = []
    found = threading.Event()

    def reader():
        for raw in proc.stdout:
            item, rest = parse(raw)
            if rest:
                proc.log_lines.append(rest)
            if item is not None:
                lines.append(item)
                if until(item):
                    found.set()
                    return

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    assert found.wait(timeout), f"timed out; got {lines}"
    return lines


def test_two_processes_exchange_typed_messages_and_garbage_is_counted(router, site):
    listener = peer("listen", router, site)
    try:
        read_json_lines(listener, lambda item: item.get("ready"))
        publisher = peer("publish", router, site, "--count", "5")
        lines = read_json_lines(listener, lambda item: "stats" in item)
        assert publisher.wait(timeout=20) == 0
        seqs = [item["seq"] for item in lines if "seq" in item]
        # Every good message arrives, in order, despite the garbage in between.
        assert seqs == [*range(1, 11), 10_000]
        assert [item["robots"] for item in lines if item.get("seq") == 3] == [["r3"]]
        stats = lines[-1]["stats"]
        assert stats["rejected"] == 3  # foreign encoding, corrupt bytes, wrong type
        assert stats["received"] == 11
        assert listener.poll() is None, "the listener must keep running after garbage"
    finally:
        out = "".join(listener.log_lines) + stop(listener)
    assert "dropped a bad payload" in out


def test_a_killed_process_token_disappears_and_a_watcher_sees_it(router, site):
    keys = Keys(site)
    settings = ServiceSettings(site=site, connect=[router], instance="watcher")
    changes: list[tuple[str, bool]] = []
    session = open_session(zenoh_config(settings))
    try:
        bus = Bus(session, keys)
        bus.watch_alive(keys.alive(), lambda key, alive: changes.append((key, alive)))
        proc = peer("alive", router, site)
        try:
            read_json_lines(proc, lambda item: item.get("ready"))
            token_key = keys.alive("peer-alive", "alive")
            deadline = time.monotonic() + 10
            while (token_key, True) not in changes and time.monotonic() < deadline:
                time.sleep(0.02)
            assert (token_key, True) in changes
            assert token_key in bus.alive_now(keys.alive(), timeout=5.0)
            os.killpg(proc.pid, signal.SIGKILL)
            killed_at = time.monotonic()
            while (token_key, False) not in changes and time.monotonic() < killed_at + 10:
                time.sleep(0.005)
            assert (token_key, False) in changes
            assert time.monotonic() - killed_at < 2.0
        finally:
            stop(proc)
    finally:
        session.close()


def test_a_service_waiting_for_a_missing_router_still_stops_on_sigterm(site):
    proc = peer("alive", "tcp/127.0.0.1:9", site)  # nothing listens on port 9
    time.sleep(1.5)
    assert proc.poll() is None
    started = time.monotonic()
    os.killpg(proc.pid, signal.SIGTERM)
    proc.wait(timeout=5)
    assert time.monotonic() - started < 3.0


def test_a_remote_only_subscriber_does_not_hear_its_own_session(router, site):
    settings = ServiceSettings(site=site, connect=[router])
    mine, other = open_session(zenoh_config(settings)), open_session(zenoh_config(settings))
    try:
        bus, theirs = Bus(mine, Keys(site)), Bus(other, Keys(site))
        heard: Inbox[Received] = Inbox()
        route = [(bus.keys.clock_tick(), pb.ClockTick)]
        bus.subscribe_routes(route, heard.put, remote_only=True)
        everything: Inbox[Received] = Inbox()
        bus.subscribe_routes(route, everything.put)
        time.sleep(0.5)  # the subscriptions reach the router
        bus.publish(bus.keys.clock_tick(), pb.ClockTick(tick=1))
        theirs.publish(theirs.keys.clock_tick(), pb.ClockTick(tick=2))
        deadline = time.monotonic() + 5
        while len(everything) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sorted(item.message.tick for item in everything.drain()) == [1, 2]
        assert [item.message.tick for item in heard.drain()] == [2]
    finally:
        mine.close()
        other.close()


def test_an_output_line_with_a_log_record_glued_on_still_parses():
    """A log record written between a JSON object and its newline is split off, not fatal."""
    item, rest = parse('{"seq": 1, "robots": ["r1"]}2026-12-18 WARNING dropped a bad payload\n')
    assert item == {"seq": 1, "robots": ["r1"]}
    assert rest == "2026-12-18 WARNING dropped a bad payload"
    assert parse("plain log line\n") == (None, "plain log line\n")
    assert parse("{not json\n") == (None, "{not json\n")
