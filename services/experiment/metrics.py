"""The numbers of one run, from its record (pure: no zenoh, no processes).

:func:`run_metrics` reads the lines of an ``aisle sim --record`` file (as dicts, in order) and
returns a flat dict of what the experiment compares. Definitions:

``robot_deliveries``, ``human_deliveries``, ``encounters``, ``collisions``, ``safety_stops``,
``rack_violations``, ``plans_rejected``, ``bus_rejects``
    The simulator's counters from the end line (the whole run).
``total_deliveries``
    Robot plus human deliveries.
``encounters_per_min``
    Encounters / (duration / 60 s); the duration is the end line's sim time.
``encounter_times_s``
    The sim time of every encounter event (for the encounters-over-time figure).
``encounters_by_situation``
    Encounters counted by what the worker and the robot were doing in the cycle before
    (``walking / moving``: the worker's ``HumanActivity`` and the robot's ``MotionState``,
    lower case without prefix; ``walking (deviating)`` when the worker's true ``deviating``
    flag was on): whether workers walk into moving robots, or robots drive up to waiting or
    working workers, says which part of the system an encounter is owed to.
``replans_by_cause`` / ``replans``
    The fleet manager's ``replan`` events counted by cause (``REPLAN_CAUSE_NEW_JOB`` becomes
    ``new_job``), and their total.
``plan_latency_ms_p50`` / ``plan_latency_ms_p95``
    Percentiles (linear interpolation) of the nonzero ``latency_us`` of those events, in ms;
    None without any. Wall-clock times: the only numbers that differ between identical runs.
``human_replans`` / ``human_replans_by_cause``
    The human-aware planner's ``human_replan`` events, in all and by cause.
``human_waiting_s`` / ``human_stopped_s``
    Worker-seconds spent waiting for a plan / told to stop (activities ``WAITING`` and
    ``STOPPED``): what the workers lose to the planner.
``deviations``
    Stretches of cycles in which a worker's true ``deviating`` flag is on.
``hir_detected``
    The fraction of deviations for which HIR reported that worker as deviating between the
    first cycle of the stretch and the first cycle after it; None without HIR reports or
    deviations.
``hir_detection_delay_s``
    The mean, over detected deviations, of the time from the first cycle of the stretch to the
    first such report (the report's ``sim_ms``); None when no deviation was detected.
``hir_destination_predicted``
    The fraction of deviations whose destination (the last ``deviation_target`` of the
    stretch, after any change of mind) a report *predicted* no later than the worker's arrival
    there (the first cycle within ``arrival_radius_m`` of the node, for that target; without
    node positions, or if they never arrive, the end of the stretch). A report predicts a node
    when the node is the goal of one of its paths (the goals HIR passes to the planner) or
    its most probable goal. None without HIR reports or deviations.

Times are the record's sim milliseconds: a cycle line's ``t`` is the world time after that
cycle, which is also the ``sim_ms`` of the states the other services see next.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.common.errors import AisleError

CAUSE_PREFIX = "REPLAN_CAUSE_"
WAITING, STOPPED = 5, 4
"""The HumanActivity values of a worker waiting for a plan and of one told to stop."""
ACTIVITY_NAMES = {1: "idle", 2: "walking", 3: "dwelling", 4: "stopped", 5: "waiting"}
"""HumanActivity values by name (as in the proto, lower case, no prefix)."""
MOTION_NAMES = {
    1: "stopped",
    2: "waiting",
    3: "moving",
    4: "lifting",
    5: "setting_down",
    6: "safety_stop",
    7: "blocked",
}
"""MotionState values by name (as in the proto, lower case, no prefix)."""
ARRIVAL_RADIUS_M = 0.5
"""A worker within this distance of their deviation target has arrived (half a node spacing)."""

NodePositions = Mapping[str, tuple[float, float]]


class MetricsError(AisleError, ValueError):
    """A record the metrics cannot be computed from (no header, no end line)."""


@dataclass
class _Deviation:
    """One stretch of a worker's deviating flag, as the record shows it."""

    human: str
    start_ms: int
    target: str = ""
    end_ms: int | None = None
    arrived_ms: int | None = None  # at the current target


@dataclass
class _Report:
    """What one HIR report says about one worker."""

    t_ms: int
    deviating: bool
    predicted: frozenset[str]


@dataclass
class _Tally:
    """Everything collected in one pass over the record."""

    period_ms: int = 100
    end: dict[str, Any] | None = None
    encounter_times_s: list[float] = field(default_factory=list)
    replans: Counter[str] = field(default_factory=Counter)
    latencies_ms: list[float] = field(default_factory=list)
    human_replans: Counter[str] = field(default_factory=Counter)
    open_deviations: dict[str, _Deviation] = field(default_factory=dict)
    deviations: list[_Deviation] = field(default_factory=list)
    reports: dict[str, list[_Report]] = field(default_factory=dict)
    activity_cycles: Counter[int] = field(default_factory=Counter)
    encounter_situations: Counter[str] = field(default_factory=Counter)
    last_cycle: Mapping[str, Any] | None = None
    last_t_ms: int = 0


def read_record(path: str | Path) -> Iterator[dict[str, Any]]:
    """The lines of a record file as dicts (blank lines skipped)."""
    with Path(path).open(encoding="utf-8") as lines:
        for line in lines:
            if line.strip():
                yield json.loads(line)


def cause_name(cause: str | None) -> str:
    """``REPLAN_CAUSE_NEW_JOB`` -> ``new_job`` (protobuf JSON omits the zero value)."""
    return (cause or "REPLAN_CAUSE_UNSPECIFIED").removeprefix(CAUSE_PREFIX).lower()


def predicted_nodes(report: Mapping[str, Any]) -> frozenset[str]:
    """The nodes a HIR report predicts as destinations: its paths' goals and its top goal."""
    nodes = {str(p.get("goal", "")) for p in report.get("paths", [])}
    goals = report.get("goals", [])
    if goals:
        nodes.add(str(max(goals, key=lambda g: float(g.get("probability", 0.0))).get("goal", "")))
    nodes.discard("")
    return frozenset(nodes)


def _percentile(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if values else None


def _situation(before: Mapping[str, Any], encounter: Mapping[str, Any]) -> str:
    """``<worker activity> / <robot motion>`` in the cycle ``before`` an encounter."""
    human_id, robot_id = encounter.get("human_id"), encounter.get("robot_id")
    human = next((h for h in before.get("humans", []) if h[0] == human_id), None)
    motion = next((r[4] for r in before.get("robots", []) if r[0] == robot_id), 0)
    worker = ACTIVITY_NAMES.get(human[3], "unknown") if human else "unknown"
    if human and human[4]:
        worker += " (deviating)"
    return f"{worker} / {MOTION_NAMES.get(motion, 'unknown')}"


def _cycle(tally: _Tally, data: Mapping[str, Any], positions: NodePositions | None) -> None:
    t = int(data["t"])
    tally.last_t_ms = t
    before, tally.last_cycle = tally.last_cycle or data, data
    for event in data.get("events", []):
        if "encounter" in event:
            tally.encounter_times_s.append(int(event.get("sim_ms", t)) / 1000)
            tally.encounter_situations[_situation(before, event["encounter"])] += 1
        elif "replan" in event:
            replan = event["replan"]
            tally.replans[cause_name(replan.get("cause"))] += 1
            latency_us = int(replan.get("latency_us", 0))
            if latency_us > 0:
                tally.latencies_ms.append(latency_us / 1000)
        elif "human_replan" in event:
            tally.human_replans[cause_name(event["human_replan"].get("cause"))] += 1
    for human, x, y, activity, deviating, target, _plan in data.get("humans", []):
        tally.activity_cycles[activity] += 1
        current = tally.open_deviations.get(human)
        if deviating and current is None:
            current = tally.open_deviations[human] = _Deviation(human, t)
        if current is None:
            continue
        if not deviating:
            current.end_ms = t
            tally.deviations.append(tally.open_deviations.pop(human))
            continue
        if target != current.target:
            current.target, current.arrived_ms = target, None
        if current.arrived_ms is None and positions is not None and target in positions:
            tx, ty = positions[target]
            if math.hypot(x - tx, y - ty) <= ARRIVAL_RADIUS_M:
                current.arrived_ms = t
    for report in data.get("hir", []):
        human = str(report.get("human_id", ""))
        tally.reports.setdefault(human, []).append(
            _Report(
                int(report.get("sim_ms", t)),
                bool(report.get("deviating", False)),
                predicted_nodes(report),
            )
        )


def _tally(lines: Iterable[Mapping[str, Any]], positions: NodePositions | None) -> _Tally:
    tally = _Tally()
    header_seen = False
    for data in lines:
        kind = data.get("kind")
        if kind == "header":
            header_seen = True
            tally.period_ms = int(data.get("period_ms", 100))
        elif kind == "cycle":
            _cycle(tally, data, positions)
        elif kind == "end":
            tally.end = dict(data)
    if not header_seen:
        raise MetricsError("the record has no header line")
    if tally.end is None:
        raise MetricsError("the record has no end line: the run was cut off")
    for open_deviation in tally.open_deviations.values():
        open_deviation.end_ms = tally.last_t_ms + tally.period_ms
        tally.deviations.append(open_deviation)
    tally.deviations.sort(key=lambda d: (d.start_ms, d.human))
    return tally


def _hir_metrics(tally: _Tally) -> dict[str, Any]:
    """Detection and destination prediction over the deviations (see the module docstring)."""
    if not tally.reports or not tally.deviations:
        return {
            "hir_detected": None,
            "hir_detection_delay_s": None,
            "hir_destination_predicted": None,
        }
    delays: list[float] = []
    predicted = 0
    for deviation in tally.deviations:
        assert deviation.end_ms is not None
        reports = tally.reports.get(deviation.human, [])
        first = next(
            (
                r.t_ms
                for r in reports
                if r.deviating and deviation.start_ms <= r.t_ms <= deviation.end_ms
            ),
            None,
        )
        if first is not None:
            delays.append((first - deviation.start_ms) / 1000)
        deadline = deviation.arrived_ms if deviation.arrived_ms is not None else deviation.end_ms
        if any(
            deviation.start_ms <= r.t_ms <= deadline and deviation.target in r.predicted
            for r in reports
        ):
            predicted += 1
    count = len(tally.deviations)
    return {
        "hir_detected": round(len(delays) / count, 4),
        "hir_detection_delay_s": round(sum(delays) / len(delays), 3) if delays else None,
        "hir_destination_predicted": round(predicted / count, 4),
    }


def run_metrics(
    lines: Iterable[Mapping[str, Any]], positions: NodePositions | None = None
) -> dict[str, Any]:
    """The metrics of one run (see the module docstring) from its record lines, in order.

    ``positions`` maps node ids to ``(x, y)`` metres, to tell when a worker has arrived at
    their deviation target; without it the end of the deviation stands for the arrival.
    Raises :class:`MetricsError` for a record without header or end line.
    """
    tally = _tally(lines, positions)
    assert tally.end is not None
    counters = {str(k): int(v) for k, v in tally.end.get("counters", {}).items()}
    duration_s = int(tally.end.get("t", tally.last_t_ms)) / 1000
    robot, human = counters.get("robot_deliveries", 0), counters.get("human_deliveries", 0)
    encounters = counters.get("encounters", 0)
    return {
        "duration_s": duration_s,
        "robot_deliveries": robot,
        "human_deliveries": human,
        "total_deliveries": robot + human,
        "encounters": encounters,
        "encounters_per_min": round(encounters / (duration_s / 60), 4) if duration_s else 0.0,
        "collisions": counters.get("collisions", 0),
        "safety_stops": counters.get("safety_stops", 0),
        "rack_violations": counters.get("rack_violations", 0),
        "plans_rejected": counters.get("plans_rejected", 0),
        "bus_rejects": counters.get("bus_rejects", 0),
        "replans": sum(tally.replans.values()),
        "replans_by_cause": dict(sorted(tally.replans.items())),
        "plan_latency_ms_p50": _percentile(tally.latencies_ms, 50),
        "plan_latency_ms_p95": _percentile(tally.latencies_ms, 95),
        "human_replans": sum(tally.human_replans.values()),
        "human_replans_by_cause": dict(sorted(tally.human_replans.items())),
        "human_waiting_s": tally.activity_cycles[WAITING] * tally.period_ms / 1000,
        "human_stopped_s": tally.activity_cycles[STOPPED] * tally.period_ms / 1000,
        "deviations": len(tally.deviations),
        **_hir_metrics(tally),
        "encounter_times_s": tally.encounter_times_s,
        "encounters_by_situation": dict(sorted(tally.encounter_situations.items())),
    }


def record_metrics(path: str | Path, positions: NodePositions | None = None) -> dict[str, Any]:
    """:func:`run_metrics` of a record file."""
    return run_metrics(read_record(path), positions)
