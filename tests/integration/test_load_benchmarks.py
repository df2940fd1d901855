"""The load benchmarks in short variants: the whole stack as processes, a REST burst, a soak.

Each runs the benchmark module as ``python -m benchmarks.<name>`` with a small configuration
and a result file in a temporary folder, then checks the figures it wrote.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
SERVICES = {"sim", "fleet", "hap", "hir", "gateway"}


def _bench(name: str, out: Path, *args: str, timeout: float) -> dict[str, Any]:
    command = [sys.executable, "-m", f"benchmarks.{name}", "--out", str(out), *args]
    done = subprocess.run(
        command, cwd=REPO, capture_output=True, text=True, timeout=timeout, check=False
    )
    assert done.returncode == 0, f"{name} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return json.loads(out.read_text())


def _check_run(run: dict[str, Any], robots: int) -> None:
    """The shape of one stack run and what must hold in any of them."""
    assert run["robots"] == robots
    orders = run["orders"]
    assert orders["offered"] > 0
    assert orders["planned"] > 0, "no order got a plan"
    assert run["plan_latency_ms"]["count"] > 0
    assert 0 < run["plan_latency_ms"]["p50"] <= run["plan_latency_ms"]["p95"]
    assert run["plan_latency_ms"]["p95"] <= run["plan_latency_ms"]["max"]
    sim = run["sim"]
    assert sim["exit_code"] == 0 and sim["cycles"] > 0
    assert sim["cycle_overruns"] is not None and sim["collisions"] == 0
    assert set(run["peak_memory_mb"]) == SERVICES
    assert all(mb > 0 for mb in run["peak_memory_mb"].values())
    assert run["series"], "no time series"
    row = run["series"][-1]
    assert {"t_s", "sim_s", "offered", "planned", "unplanned", "rss_mb"} <= set(row)
    assert isinstance(run["keeps_up"], bool)
    assert run["robots_stuck"]["count"] == 0, run["robots_stuck"]


def test_scale_benchmark_short_variant(tmp_path: Path) -> None:
    """A few robots on the shipped layout, 10x: the stack runs, orders get planned."""
    data = _bench(
        "scale",
        tmp_path / "scale.json",
        *("--layout", "default", "--robots", "8", "--workers", "1", "--speed", "10"),
        *("--duration", "150", "--rate", "0.15", "--baseline-robots", "0"),
        timeout=150,
    )
    assert "summary" in data and data["options"]["robots"] == 8
    _check_run(data["load"], 8)
    assert "baseline" not in data
    # The fleet's health beacon in the series: its searches and the worker's requests.
    series = data["load"]["series"]
    assert any(row["fleet_searches"].get("planned", 0) > 0 for row in series)
    requests = series[-1]["fleet_requests"]
    assert requests.get("human_windows", 0) > 0 and "human_windows_ms" in requests


def test_rest_burst_short_variant(tmp_path: Path) -> None:
    """A few hundred concurrent POSTs: every order stored once, listed once."""
    data = _bench(
        "rest_burst",
        tmp_path / "burst.json",
        *("--orders", "300", "--concurrency", "8"),
        timeout=120,
    )
    assert data["orders"] == 300 and data["stored"] == 300 and data["listed"] == 300
    assert all(data["checks"].values()), data["checks"]
    post = data["post_latency_ms"]
    assert post["count"] == 299 and 0 < post["p50"] <= post["p99"] <= post["max"]
    assert data["get_latency_ms"]["idle"]["count"] > 0
    assert data["get_latency_ms"]["during_burst"]["count"] > 0


def test_fleet_cpu_short_variant_decides_the_same_every_run(tmp_path: Path) -> None:
    """In lockstep the fleet's plans do not depend on the machine: two runs, one digest, nor
    on the collector's tuning (the second runs with CPython's defaults). With its output
    1.5 s late the simulator rejects plans made for where robots were."""
    args = ("--layout", "default", "--robots", "8", "--duration", "90", "--baseline-robots", "0")
    first = _bench("fleet_cpu", tmp_path / "a.json", *args, timeout=120)["load"]
    again = _bench("fleet_cpu", tmp_path / "b.json", *args, "--collector", "default", timeout=120)[
        "load"
    ]
    assert first["plans"] > 0 and first["fleet_cpu_s"] > 0 and first["windows"]
    young = [run["collector"]["by_generation"]["0"]["collections"] for run in (first, again)]
    assert young[1] > young[0] >= 0  # tuned, the young generation is collected less often
    assert first["plans_digest"] == again["plans_digest"] and first["plans"] == again["plans"]
    assert first["plans_rejected"] == 0 and first["collisions"] == 0
    late = _bench("fleet_cpu", tmp_path / "c.json", *args, "--plan-delay-steps", "15", timeout=120)
    assert late["load"]["plans_digest"] != first["plans_digest"]


def test_fleet_cpu_with_a_late_fleet_starts_plans_after_the_gap_between_cycles(
    tmp_path: Path,
) -> None:
    """A fleet coming to a cycle every 8 world steps: its plans start 0.8 s after the
    states, and the run still decides the same every time (no wall clock in it)."""
    args = ("--layout", "default", "--robots", "8", "--duration", "90", "--baseline-robots", "0")
    runs = [
        _bench("fleet_cpu", tmp_path / f"{k}.json", *args, "--cycle-steps", "8", timeout=120)
        for k in "ab"
    ]
    late, again = (run["load"] for run in runs)
    assert late["cycle_steps"] == 8 and late["plan_lead_max_ms"] == 800
    assert late["plans"] > 0 and late["replans_by_cause"]["REPLAN_CAUSE_NEW_JOB"] > 0
    assert late["plans_digest"] == again["plans_digest"]
    assert late["collisions"] == 0


def test_fleet_starved_short_variant_lets_the_world_move_on_while_a_starved_fleet_plans(
    tmp_path: Path,
) -> None:
    """On 0.2 % of a core each fleet cycle stands for 500 times its wall time, so the world
    takes more steps per cycle than on a whole core (a cycle that plans takes over 0.2 ms);
    orders still get done on this small layout."""
    args = ("--layout", "default", "--robots", "8", "--workers", "1", "--duration", "120")
    data = _bench(
        "fleet_starved",
        tmp_path / "s.json",
        *args,
        "--share",
        "0.002",
        "--baseline-share",
        "1",
        timeout=300,
    )
    starved, whole = data["load"], data["baseline"]
    assert (starved["share"], whole["share"]) == (0.002, 1.0)
    for run in (starved, whole):
        assert run["fleet_cycles"] > 0 and run["windows"] and run["searches"]["planned"] > 0
        assert run["done"] > 0 and run["collisions"] == 0
        assert run["windows"][-1]["sim_s"] >= 90
    assert starved["sim_steps_per_cycle"] > whole["sim_steps_per_cycle"] >= 1
    assert starved["plan_lead_max_ms"] > whole["plan_lead_max_ms"] >= 100
    assert starved["replans_by_cause"]["REPLAN_CAUSE_NEW_JOB"] > 0
    assert starved["fleet_cycles"] < whole["fleet_cycles"]
    assert data["summary"].startswith("8 robots, 120 s, seed 1: share 0.002:")


def test_fleet_starved_with_intention_recognition_charges_the_requests_to_the_fleet(
    tmp_path: Path,
) -> None:
    """With ``--hap-mode phir`` the human-aware planner reacts to an in-process HIR, and
    with ``--requests charged`` the time the fleet takes answering its requests moves the
    world on too: on 0.2 % of a core the world takes more steps per fleet cycle than when
    the requests are free, and the requests are counted by kind."""
    args = ("--layout", "default", "--robots", "8", "--workers", "2", "--duration", "120")
    args += ("--hap-mode", "phir", "--share", "0.002", "--baseline-share", "0")
    charged = _bench(
        "fleet_starved", tmp_path / "c.json", *args, "--requests", "charged", timeout=300
    )["load"]
    free = _bench("fleet_starved", tmp_path / "f.json", *args, timeout=300)["load"]
    assert (charged["hap_mode"], charged["requests_charged"]) == ("phir", True)
    assert free["requests_charged"] is False
    for run in (charged, free):
        assert run["requests"]["human_windows"] > 0 and run["requests"]["interrupt"] > 0
        assert set(run["requests_s"]) == set(run["requests"])
        assert run["collisions"] == 0
    assert charged["sim_steps_per_cycle"] > free["sim_steps_per_cycle"]


@pytest.mark.slow
def test_soak_an_hour_at_10x(tmp_path: Path) -> None:
    """An hour of sim time (six minutes): no collision, no stuck robot, memory flat."""
    data = _bench(
        "scale",
        tmp_path / "soak.json",
        *("--layout", "default", "--robots", "20", "--workers", "1", "--speed", "10"),
        *("--duration", "3600", "--baseline-robots", "0"),
        timeout=1200,
    )
    run = data["load"]
    _check_run(run, 20)
    assert run["orders"]["done"] > 0
    for service, memory in run["memory_mb"].items():
        assert memory["growth_second_half"] <= max(30.0, 0.15 * memory["middle"]), service
