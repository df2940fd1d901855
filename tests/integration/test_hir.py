"""Intention recognition and the human-aware planner over a real router, with the whole stack."""

from __future__ import annotations

import dataclasses
import itertools
import json
import sys
import time
from pathlib import Path

import pytest

from services.common.layout import load_layout
from services.sim.scenario import DeviationSpec, generate_scenario, save_scenario
from tests.conftest import aisle_cmd, spawn, stop

pytestmark = pytest.mark.integration

DURATION_S = 120


def deviating_scenario(path: Path) -> tuple[Path, str]:
    """One worker who, 25 s in, leaves their path for the far corner goal zone."""
    layout = load_layout("default")
    base = generate_scenario(layout, 7, robots=8, humans=1, duration_s=DURATION_S)
    target = "n26_19"  # the north-east corner goal: the worker starts at the south entry
    assert target in layout.human_goals
    scenario = dataclasses.replace(
        base, deviations=(DeviationSpec(human="h1", at_s=25.0, targets=(target,), linger_s=8),)
    )
    save_scenario(scenario, path)
    return path, target


def run_stack(router: str, site: str, scenario: Path, record: Path, mode: str) -> list[dict]:
    services = [
        spawn(aisle_cmd("fleet", "--connect", router, "--site", site)),
        spawn(aisle_cmd("hap", "--connect", router, "--site", site, "--hir-mode", mode)),
    ]
    wait_for = "fleet,hap"
    if mode != "nhir":
        services.append(
            spawn(aisle_cmd("hir", "--connect", router, "--site", site, "--hir-mode", mode))
        )
        wait_for += ",hir"
    sim = spawn(
        aisle_cmd(
            "sim",
            "--connect",
            router,
            "--site",
            site,
            "--clock",
            "lockstep",
            "--scenario",
            str(scenario),
            "--human-plans",
            "hap",
            "--wait-for",
            wait_for,
            "--record",
            str(record),
        )
    )
    try:
        out, _ = sim.communicate(timeout=400)
        assert sim.returncode == 0, out[-3000:]
    finally:
        stop(sim)
        logs = [stop(p) for p in services]
    lines = [json.loads(x) for x in record.read_text().splitlines()]
    assert lines[-1]["kind"] == "end", logs
    return lines


@pytest.mark.timeout(400)
def test_hir_flags_the_deviation_and_names_the_destination(router, site, tmp_path):
    scenario, target = deviating_scenario(tmp_path / "scenario.json")
    lines = run_stack(router, site, scenario, tmp_path / "phir.jsonl", "phir")
    cycles = [x for x in lines if x["kind"] == "cycle"]
    started = next(c["t"] for c in cycles if c["humans"][0][4])
    arrived = next(c["t"] for c in cycles if c["t"] > started and not c["humans"][0][4])
    reports = [(c["t"], r) for c in cycles for r in c.get("hir", []) if r.get("deviating")]
    assert reports, "HIR reported the deviation"
    flagged = reports[0][0]
    # The worker leaves the allowed area within about a second of turning away; then 4
    # cycles of the paper's rule, and one cycle of transport.
    assert started <= flagged <= started + 3000, (started, flagged)
    named = [
        t
        for t, r in reports
        if t < arrived
        and (
            target in {p["goal"] for p in r.get("paths", [])}
            or max(r.get("goals", []), key=lambda g: g.get("probability", 0.0))["goal"] == target
        )
    ]
    assert named, "the true destination was predicted before the worker got there"
    hap = [e["human_replan"] for c in cycles for e in c["events"] if "human_replan" in e]
    assert any(h.get("cause") == "REPLAN_CAUSE_HIR" for h in hap), "hap reacted to HIR"
    assert lines[-1]["counters"]["collisions"] == 0


def robot_entries(lines: list[dict]) -> list[tuple[int, str]]:
    """Encounters in which the robot moved into the worker's safety region 1: the robot's
    position changed in the cycle before (a worker walking up to a standing robot is an
    encounter too, but not a robot entering the worker's region)."""
    cycles = [x for x in lines if x["kind"] == "cycle"]
    entries = []
    for before, now in itertools.pairwise(cycles):
        where = {r[0]: (r[1], r[2]) for r in before["robots"]}
        for event in now["events"]:
            if "encounter" in event:
                robot = event["encounter"]["robot_id"]
                moved = where.get(robot) != next(
                    (r[1], r[2]) for r in now["robots"] if r[0] == robot
                )
                if moved:
                    entries.append((now["t"], robot))
    return entries


def deviation_encounters(lines: list[dict]) -> int:
    """Encounters while the worker deviates (the simulator's true flag)."""
    return sum(
        1
        for c in lines
        if c["kind"] == "cycle"
        for e in c["events"]
        if "encounter" in e and c["humans"][0][4]
    )


@pytest.mark.timeout(600)
def test_phir_avoids_encounters_that_nhir_has(router, tmp_path):
    scenario, _ = deviating_scenario(tmp_path / "scenario.json")
    phir_lines = run_stack(router, "cmp-phir", scenario, tmp_path / "phir.jsonl", "phir")
    nhir_lines = run_stack(router, "cmp-nhir", scenario, tmp_path / "nhir.jsonl", "nhir")
    phir, nhir = phir_lines[-1]["counters"], nhir_lines[-1]["counters"]
    print(json.dumps({"phir": phir, "nhir": nhir}), file=sys.stderr)
    assert phir["collisions"] == 0 and nhir["collisions"] == 0
    replans = [
        e["human_replan"]
        for c in phir_lines
        if c["kind"] == "cycle"
        for e in c["events"]
        if "human_replan" in e
    ]
    assert any(
        r.get("cause") == "REPLAN_CAUSE_HIR" and r.get("instruction") == "INSTRUCTION_KIND_FOLLOW"
        for r in replans
    ), "the deviating worker got a new plan"
    assert robot_entries(phir_lines) == [], "no robot drove into the worker's safety region 1"
    # What HIR is for: the encounters of the deviation (the worker off their plan). Others,
    # e.g. a worker on their plan passing a robot that stopped after they were planned, are
    # the same in both modes' reach.
    assert deviation_encounters(nhir_lines) > deviation_encounters(phir_lines), (
        "nhir has safety stops during the deviation that phir avoids"
    )


@pytest.mark.timeout(120)
def test_hap_falls_back_to_nhir_while_hir_is_gone_and_says_so(router, site, tmp_path):
    from services.common.bus import Bus, Inbox, open_session, zenoh_config
    from services.common.keys import Keys
    from services.common.pb.aisle.v1 import aisle_pb2 as pb
    from services.common.settings import ServiceSettings

    def hir():
        return spawn(aisle_cmd("hir", "--connect", router, "--site", site, "--hir-mode", "phir"))

    session = open_session(zenoh_config(ServiceSettings(site=site, connect=[router])))
    try:
        bus = Bus(session, Keys(site))
        alerts: Inbox = Inbox()
        bus.subscribe(bus.keys.events("alert"), pb.Event, alerts.put)
        procs = [
            spawn(aisle_cmd("fleet", "--connect", router, "--site", site)),
            spawn(aisle_cmd("hap", "--connect", router, "--site", site, "--hir-mode", "phir")),
            spawn(aisle_cmd("sim", "--connect", router, "--site", site, "--speed", "2")),
        ]
        first = hir()
        try:
            # On a loaded machine hir may come up after hap has noticed it missing: wait for
            # it, then for any alert about its absence to be cleared.
            deadline = time.monotonic() + 30.0
            while not bus.alive_now(bus.keys.alive("hir", "*")):
                assert time.monotonic() < deadline, "hir never came up"
                time.sleep(0.2)
            time.sleep(2.0)
            early = [a.message.alert for a in alerts.drain()]
            assert not early or early[-1].cleared, "no alert left standing while hir runs"
            first.kill()
            gone = alerts.get(timeout=15.0)
            assert gone is not None, "hap raised an alert when hir died"
            assert gone.message.alert.dependency == "hir" and not gone.message.alert.cleared
            assert "nhir" in gone.message.alert.message
            second = hir()
            try:
                back = alerts.get(timeout=15.0)
                assert back is not None and back.message.alert.cleared, "cleared when hir is back"
            finally:
                stop(second)
        finally:
            stop(first)
            for proc in procs:
                stop(proc)
    finally:
        session.close()
