"""Run metrics on a small synthetic record: counters, rates, replans, latency, HIR measures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from services.experiment.metrics import (
    MetricsError,
    cause_name,
    predicted_nodes,
    record_metrics,
    run_metrics,
)

DURATION_MS = 120_000
POSITIONS = {"g1": (10.0, 0.0), "g2": (20.0, 0.0), "g3": (0.0, 10.0), "g4": (5.0, 5.0)}


def report(t: int, human: str, deviating: bool, paths: list[str], goals=None) -> dict[str, Any]:
    """A HirReport as the record holds it (int64 sim_ms as a string)."""
    return {
        "human_id": human,
        "deviating": deviating,
        "goals": [{"goal": g, "probability": p} for g, p in (goals or {}).items()],
        "paths": [{"goal": g, "nodes": ["x", g], "probability": 0.5} for g in paths],
        "mode": "phir",
        "sim_ms": str(t),
    }


def replan(t: int, cause: str | None, latency_us: int) -> dict[str, Any]:
    """A fleet replan event (protobuf JSON omits a zero cause and latency)."""
    body: dict[str, Any] = {"robot_id": "r001"}
    if cause:
        body["cause"] = cause
    if latency_us:
        body["latency_us"] = str(latency_us)
    return {"seq": "1", "sim_ms": str(t), "replan": body}


def synthetic_record(*, late_g1_report: bool = False) -> list[dict[str, Any]]:
    """120 s, two workers.

    h1 deviates at 1.0 s towards g1, arrives there at 3.0 s, is back on plan at 5.0 s; HIR
    flags them at 1.5 s and predicts g1 at 2.5 s (or, with ``late_g1_report``, only at 3.5 s,
    after the arrival). h2 deviates at 2.0-4.0 s towards g3 and never gets there; HIR flags
    them at 3.0 s but predicts g4, and g3 only at 4.5 s, after the deviation.
    """
    events: dict[int, list[dict[str, Any]]] = {
        200: [replan(200, "REPLAN_CAUSE_NEW_JOB", 1000), replan(200, None, 0)],
        300: [replan(300, "REPLAN_CAUSE_NEW_JOB", 2000)],
        400: [replan(400, "REPLAN_CAUSE_HUMAN_PLAN", 3000)],
        500: [replan(500, "REPLAN_CAUSE_NEW_JOB", 4000)],
        600: [
            {
                "seq": "2",
                "sim_ms": "600",
                "human_replan": {"human_id": "h1", "cause": "REPLAN_CAUSE_HIR"},
            }
        ],
        30_000: [
            {"seq": "3", "sim_ms": "30000", "encounter": {"robot_id": "r001", "human_id": "h1"}}
        ],
        90_000: [
            {"seq": "4", "sim_ms": "90000", "encounter": {"robot_id": "r001", "human_id": "h2"}}
        ],
    }
    g1_at = 3500 if late_g1_report else 2500
    hir: dict[int, list[dict[str, Any]]] = {
        1000: [report(1000, "h1", False, [])],
        1500: [report(1500, "h1", True, ["g2"])],
        g1_at: [report(g1_at, "h1", True, ["g2", "g1"])],
        3000: [report(3000, "h2", True, ["g4"], {"g3": 0.2, "g4": 0.8})],
        4500: [report(4500, "h2", True, ["g3"])],
    }
    lines: list[dict[str, Any]] = [
        {"kind": "header", "period_ms": 100, "robots": ["r001"], "humans": ["h1", "h2"]}
    ]
    for t in range(100, DURATION_MS + 1, 100):
        h1_deviating = 1000 <= t < 5000
        h1_xy = POSITIONS["g1"] if 3000 <= t < 5000 else (0.0, 0.0)
        h2_deviating = 2000 <= t < 4000
        cycle: dict[str, Any] = {
            "kind": "cycle",
            "t": t,
            "robots": [["r001", 1.0, 1.0, 0.0, 1 if t < 60_000 else 3, "n1", "", "p1"]],
            "humans": [
                ["h1", *h1_xy, 2, h1_deviating, "g1" if h1_deviating else "", "h1-1"],
                [
                    "h2",
                    0.0,
                    0.0,
                    5 if t <= 10_000 else 2,
                    h2_deviating,
                    "g3" if h2_deviating else "",
                    "h2-1",
                ],
            ],
            "events": events.get(t, []),
        }
        if t in hir:
            cycle["hir"] = hir[t]
        lines.append(cycle)
    counters = {
        "robot_deliveries": 5,
        "human_deliveries": 2,
        "encounters": 2,
        "collisions": 0,
        "rack_violations": 0,
        "safety_stops": 3,
        "plans_rejected": 0,
        "bus_rejects": 0,
    }
    lines.append({"kind": "end", "t": DURATION_MS, "counters": counters})
    return lines


def test_counters_deliveries_and_encounter_rate():
    m = run_metrics(synthetic_record(), POSITIONS)
    assert m["duration_s"] == 120.0
    assert (m["robot_deliveries"], m["human_deliveries"], m["total_deliveries"]) == (5, 2, 7)
    assert m["encounters"] == 2
    assert m["encounters_per_min"] == pytest.approx(1.0)  # 2 in two minutes
    assert m["encounter_times_s"] == [30.0, 90.0]
    # h1 walks into the stopped robot; the robot, moving by then, meets h2 walking.
    assert m["encounters_by_situation"] == {"walking / moving": 1, "walking / stopped": 1}
    assert (m["collisions"], m["safety_stops"]) == (0, 3)
    assert (m["human_waiting_s"], m["human_stopped_s"]) == (10.0, 0.0)  # h2 until 10 s


def test_replans_by_cause_and_latency_percentiles():
    m = run_metrics(synthetic_record(), POSITIONS)
    assert m["replans_by_cause"] == {"human_plan": 1, "new_job": 3, "unspecified": 1}
    assert m["replans"] == 5
    # the nonzero latencies 1, 2, 3, 4 ms; linear interpolation
    assert m["plan_latency_ms_p50"] == pytest.approx(2.5)
    assert m["plan_latency_ms_p95"] == pytest.approx(3.85)
    assert m["human_replans"] == 1
    assert m["human_replans_by_cause"] == {"hir": 1}


def test_detection_delay_is_the_mean_over_detected_deviations():
    m = run_metrics(synthetic_record(), POSITIONS)
    assert m["deviations"] == 2
    assert m["hir_detected"] == 1.0
    assert m["hir_detection_delay_s"] == pytest.approx((0.5 + 1.0) / 2)


def test_destination_counts_only_predictions_before_arrival_or_the_end():
    # h1's g1 predicted at 2.5 s, before arriving at 3.0 s; h2's g3 only after the deviation
    assert run_metrics(synthetic_record(), POSITIONS)["hir_destination_predicted"] == 0.5
    late = synthetic_record(late_g1_report=True)  # g1 predicted after the arrival
    assert run_metrics(late, POSITIONS)["hir_destination_predicted"] == 0.0
    # without node positions the end of the deviation (5.0 s) stands for the arrival
    assert run_metrics(late)["hir_destination_predicted"] == 0.5


def test_the_final_target_after_a_change_of_mind_is_the_destination():
    lines = synthetic_record()
    for line in lines:
        if line["kind"] == "cycle" and 2800 <= line["t"] < 5000:
            line["humans"][0][5] = "g3"  # h1 changes their mind: g1 -> g3, never predicted
    # predicting the first target (g1) does not count, nor does reaching it end the window
    assert run_metrics(lines, POSITIONS)["hir_destination_predicted"] == 0.0


def test_without_hir_reports_the_hir_measures_are_none():
    lines = synthetic_record()
    for line in lines:
        line.pop("hir", None)
    m = run_metrics(lines, POSITIONS)
    assert m["deviations"] == 2
    assert m["hir_detected"] is None
    assert m["hir_detection_delay_s"] is None
    assert m["hir_destination_predicted"] is None


def test_a_deviation_still_open_at_the_end_is_counted():
    lines = synthetic_record()
    for line in lines:
        if line["kind"] == "cycle" and line["t"] >= 100_000:
            line["humans"][1][4], line["humans"][1][5] = True, "g4"
    assert run_metrics(lines, POSITIONS)["deviations"] == 3


def test_a_record_without_end_line_is_rejected(tmp_path: Path):
    path = tmp_path / "run.jsonl"
    path.write_text("\n".join(json.dumps(line) for line in synthetic_record()[:-1]) + "\n")
    with pytest.raises(MetricsError, match="no end line"):
        record_metrics(path)
    path.write_text("\n".join(json.dumps(line) for line in synthetic_record()) + "\n\n")
    assert record_metrics(path, POSITIONS)["total_deliveries"] == 7


def test_cause_names_and_predicted_nodes():
    assert cause_name("REPLAN_CAUSE_SAFETY_REGION") == "safety_region"
    assert cause_name(None) == "unspecified"
    r = report(0, "h1", True, ["g1"], {"g2": 0.7, "g3": 0.3})
    assert predicted_nodes(r) == {"g1", "g2"}  # the paths' goals and the most probable goal
    assert predicted_nodes(report(0, "h1", False, [])) == frozenset()


def test_runs_are_measured_again_from_their_records(tmp_path: Path):
    from services.common.errors import ConfigError
    from services.experiment.runner import remeasure_runs

    (tmp_path / "records").mkdir()
    record = tmp_path / "records" / "exp-phir-h1-r01.jsonl"
    record.write_text("".join(json.dumps(line) + "\n" for line in synthetic_record()))
    stale = {"mode": "phir", "humans": 1, "run": 1, "seed": 1, "status": "ok"}
    stale |= {"site": "exp-phir-h1-r01", "record": "/moved/away.jsonl", "encounters": 99}
    failed = {"mode": "nhir", "humans": 1, "run": 1, "seed": 1, "status": "failed"}
    failed |= {"site": "exp-nhir-h1-r01", "record": "/nowhere.jsonl"}
    runs = tmp_path / "runs.jsonl"
    runs.write_text(json.dumps(stale) + "\n" + json.dumps(failed) + "\n")
    assert remeasure_runs(tmp_path) == 1
    rows = {r["site"]: r for r in map(json.loads, runs.read_text().splitlines())}
    assert rows["exp-phir-h1-r01"]["encounters"] == 2
    assert rows["exp-phir-h1-r01"]["encounters_by_situation"]["walking / moving"] == 1
    assert rows["exp-nhir-h1-r01"] == failed, "a failed run has no record to measure"
    record.unlink()
    with pytest.raises(ConfigError, match="is gone"):
        remeasure_runs(tmp_path)


def test_an_encounter_situation_names_a_deviating_worker():
    from services.experiment.metrics import _situation

    before = {
        "humans": [["h1", 0.0, 0.0, 2, True, "g1", "p"], ["h2", 0.0, 0.0, 5, False, "", ""]],
        "robots": [
            ["r1", 0.0, 0.0, 0.0, 3, "n1", "", "p1"],
            ["r2", 0.0, 0.0, 0.0, 6, "n2", "", ""],
        ],
    }
    assert (
        _situation(before, {"human_id": "h1", "robot_id": "r1"}) == "walking (deviating) / moving"
    )
    assert _situation(before, {"human_id": "h2", "robot_id": "r2"}) == "waiting / safety_stop"
    assert _situation(before, {"human_id": "h9", "robot_id": "r9"}) == "unknown / unknown"
