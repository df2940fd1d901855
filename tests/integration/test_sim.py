"""The simulator over a real router: plans from another process, lockstep reproducibility."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from tests.conftest import aisle_cmd, spawn, stop
from tests.integration.jsonlines import parse

pytestmark = pytest.mark.integration

GOAL = "n16_9"
DURATION_S = 40


def run_scripted(
    router: str, site: str, record: Path, *sim_args: str, ticks: list[dict] | None = None
) -> tuple[list, list[dict]]:
    """Run sim (lockstep) with the scripted fleet; returns the plan steps and record lines.

    ``ticks``, when given, receives what the scripted fleet saw of each tick."""
    script = spawn(
        [
            sys.executable,
            "-m",
            "tests.integration.scripted_fleet",
            "--connect",
            router,
            "--site",
            site,
            "--goal",
            GOAL,
            "--until-ms",
            str(10 * DURATION_S * 1000),  # outlives the run: a leaving participant is an event,
            *(["--log-ticks"] if ticks is not None else []),
        ]
    )
    sim = spawn(
        aisle_cmd(
            "sim",
            "--connect",
            router,
            "--site",
            site,
            "--clock",
            "lockstep",
            "--duration",
            str(DURATION_S),
            "--robots",
            "3",
            "--humans",
            "0",
            "--seed",
            "3",
            "--wait-for",
            "fleet-script",
            "--record",
            str(record),
            *sim_args,
        )
    )
    try:
        sim_out, _ = sim.communicate(timeout=120)
        assert sim.returncode == 0, sim_out
    finally:
        stop(sim)
        script_out = stop(script)
    printed = [item for item, _ in map(parse, script_out.splitlines()) if item is not None]
    plan_lines = [item for item in printed if "plan" in item]
    if ticks is not None:
        ticks.extend(item for item in printed if "tick" in item)
    assert len(plan_lines) == 1, script_out
    lines = [json.loads(x) for x in record.read_text().splitlines()]
    return plan_lines[0]["plan"], lines


def test_robot_arrives_where_and_when_its_plan_says_and_runs_are_identical(router, tmp_path):
    plan, lines = run_scripted(router, "simrun1", tmp_path / "one.jsonl")
    assert lines[0]["kind"] == "header" and lines[-1]["kind"] == "end"
    enter = {}
    for resource, enter_ms, _exit in plan:
        enter.setdefault(resource, enter_ms)
    first_seen: dict[str, int] = {}
    for line in lines[1:-1]:
        r001 = next(r for r in line["robots"] if r[0] == "r001")
        first_seen.setdefault(r001[5], line["t"])
    # Never early, on every resource of the plan.
    for resource, t in first_seen.items():
        if resource in enter and t > lines[1]["t"]:
            assert t >= enter[resource], (resource, t, enter[resource])
    goal_enter = plan[-1][1]
    assert GOAL in first_seen, "the robot reached its goal"
    assert goal_enter <= first_seen[GOAL] <= goal_enter + 300
    end = lines[-1]["counters"]
    assert end["collisions"] == 0 and end["plans_rejected"] == 0
    # Same seed, same participant behaviour: byte-identical record on a fresh site.
    _, again = run_scripted(router, "simrun2", tmp_path / "two.jsonl")
    assert (tmp_path / "one.jsonl").read_bytes() == (tmp_path / "two.jsonl").read_bytes()
    assert len(again) == len(lines)


def test_with_two_steps_per_tick_the_world_steps_at_10_hz_and_the_clock_ticks_at_5(
    router, tmp_path
):
    ticks: list[dict] = []
    args = ("--steps-per-tick", "2")
    plan, lines = run_scripted(router, "simsteps", tmp_path / "steps.jsonl", *args, ticks=ticks)
    # The clock: ticks numbered one by one, 200 ms apart, each saying so.
    assert [t["tick"] for t in ticks] == list(range(len(ticks)))
    assert [t["sim_ms"] for t in ticks] == [200 * k for k in range(len(ticks))]
    assert {t["period_ms"] for t in ticks} == {200}
    assert ticks[-1]["sim_ms"] >= (DURATION_S - 1) * 1000
    # Robot states once a tick; the worker's after every world step (intention recognition
    # counts its cycles in world steps).
    assert all(t["robot_states"] == 1 for t in ticks[1:])
    assert all(t["human_states"] == 2 for t in ticks[1:])
    # The world itself: one record line per 100 ms step, and the plan still kept to the step.
    cycles = lines[1:-1]
    assert [c["t"] for c in cycles] == [100 * (k + 1) for k in range(len(cycles))]
    assert len(cycles) == DURATION_S * 10
    seen = {}
    for line in cycles:
        r001 = next(r for r in line["robots"] if r[0] == "r001")
        seen.setdefault(r001[5], line["t"])
    goal_enter = plan[-1][1]
    assert goal_enter <= seen[GOAL] <= goal_enter + 300
    assert lines[0]["steps_per_tick"] == 2 and lines[-1]["counters"]["collisions"] == 0
