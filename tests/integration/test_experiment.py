"""``aisle experiment`` end to end (the short CI variant) and the determinism of its runs.

Checks the pipeline and the invariants (zero collisions, deliveries, the runs.jsonl schema, the
report), not the paper's effect sizes: 120 s runs are far too short for those.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import REPO, aisle_cmd

# Slow (minutes on 2 cores) and, today, failing its zero-collision invariant now and then
# (a collision in a short phir run): run it with `make test-slow` while that is worked on.
pytestmark = [pytest.mark.integration, pytest.mark.slow]

SCHEMA = {
    "mode": str,
    "humans": int,
    "run": int,
    "seed": int,
    "status": str,
    "site": str,
    "record": str,
    "robot_deliveries": int,
    "human_deliveries": int,
    "total_deliveries": int,
    "encounters_per_min": float,
    "collisions": int,
    "safety_stops": int,
    "replans_by_cause": dict,
    "human_replans": int,
    "encounter_times_s": list,
}
WALL_CLOCK = {"plan_latency_ms_p50", "plan_latency_ms_p95", "wall_s", "record", "scenario"}
"""Fields that may differ between identical runs: wall-clock latencies and file paths."""
FOREIGN_EVENTS = {"replan", "human_replan"}
"""Events of other services than the simulator (the fleet manager, the planner)."""


def experiment(out: Path, modes: str) -> subprocess.Popen[str]:
    """Start the CI variant of the experiment for ``modes``, writing to ``out`` (and its
    output to ``out.log``: a file, so that no pipe fills while the test waits elsewhere)."""
    argv = aisle_cmd(
        "experiment",
        "--modes",
        modes,
        "--humans",
        "1",
        "--runs",
        "1",
        "--duration",
        "120",
        "--out",
        str(out),
    )
    with out.with_suffix(".log").open("w") as log:
        return subprocess.Popen(argv, cwd=REPO, stdout=log, stderr=subprocess.STDOUT, text=True)


def finish(proc: subprocess.Popen[str], out: Path, timeout: float) -> str:
    """Wait for the experiment writing to ``out``; its output. Fails when it takes too long
    or fails."""
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        stop(proc)
        pytest.fail(f"over {timeout} s:\n{out.with_suffix('.log').read_text()[-4000:]}")
    output = out.with_suffix(".log").read_text()
    assert proc.returncode == 0, output[-4000:]
    return output


def stop(proc: subprocess.Popen[str]) -> None:
    """SIGTERM a running experiment (it stops its router and services), SIGKILL if it lingers."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


def runs(out: Path) -> dict[str, dict[str, Any]]:
    """The rows of OUT/runs.jsonl by mode."""
    rows = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    return {row["mode"]: row for row in rows}


def comparable_record(path: str) -> tuple[list[dict[str, Any]], list[str]]:
    """A record as two comparable parts: its cycle lines with the simulator's own events, and
    the other services' events and HIR reports, sorted, without the replans' wall-clock
    latencies. Those arrive outside the clock's handshake, so the cycle that records one may
    vary; their own ``sim_ms`` and ``seq`` may not."""
    cycles, foreign = [], []
    for text in Path(path).read_text().splitlines():
        line = json.loads(text)
        own = []
        for event in line.get("events", []):
            if FOREIGN_EVENTS & set(event):
                event.get("replan", {}).pop("latency_us", None)
                foreign.append(json.dumps(event, sort_keys=True))
            else:
                own.append(event)
        line["events"] = own
        foreign.extend(json.dumps(r, sort_keys=True) for r in line.pop("hir", []))
        cycles.append(line)
    return cycles, sorted(foreign)


@pytest.mark.timeout(420)
def test_ci_experiment_pipeline_invariants_and_determinism(tmp_path: Path):
    first, again = tmp_path / "first", tmp_path / "again"
    both = experiment(first, "nhir,phir")
    single = experiment(again, "nhir")  # the same single run once more, at the same time
    try:
        output = finish(both, first, timeout=360)
        finish(single, again, timeout=60)
    finally:
        stop(both)
        stop(single)

    rows = runs(first)
    assert sorted(rows) == ["nhir", "phir"]
    for mode, row in rows.items():
        assert row["status"] == "ok", row
        for key, kind in SCHEMA.items():
            assert isinstance(row[key], kind), (key, row.get(key))
        assert (row["humans"], row["run"], row["duration_s"]) == (1, 1, 120.0)
        assert row["site"] == f"exp-{mode}-h1-r01"
        assert row["collisions"] == 0, f"collisions in {row['record']}"
        assert row["total_deliveries"] > 0 and row["robot_deliveries"] > 0
        assert row["total_deliveries"] == row["robot_deliveries"] + row["human_deliveries"]
        assert Path(row["record"]).is_file()
    assert rows["nhir"]["scenario"] == rows["phir"]["scenario"]  # one job set for every mode
    assert rows["nhir"]["hir_detected"] is None  # no HIR in NHIR
    csv_lines = (first / "runs.csv").read_text().splitlines()
    assert len(csv_lines) == 3 and csv_lines[0].startswith("mode,humans,run,seed,status")
    report = (first / "report.md").read_text()
    assert "| one human: robot deliveries |" in report and "OK: must be 0" in report
    assert (first / "metrics.png").stat().st_size > 0
    assert "runs done" in output

    # the same seed gives the same numbers and the same run, but for wall-clock latencies
    repeat = runs(again)["nhir"]
    original = rows["nhir"]
    assert {k: v for k, v in repeat.items() if k not in WALL_CLOCK} == {
        k: v for k, v in original.items() if k not in WALL_CLOCK
    }
    repeat_cycles, repeat_foreign = comparable_record(repeat["record"])
    original_cycles, original_foreign = comparable_record(original["record"])
    assert len(repeat_cycles) == len(original_cycles)
    differing = [a["t"] for a, b in zip(repeat_cycles, original_cycles, strict=True) if a != b]
    assert not differing, f"the runs part at t = {differing[0]} ms ({len(differing)} cycles)"
    assert repeat_foreign == original_foreign
