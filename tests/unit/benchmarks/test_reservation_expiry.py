"""The expiry benchmark's workload, small, on the shipped layout: both tables end the same."""

from unittest.mock import patch

from benchmarks import reservation_expiry as bench
from services.common.layout import load_layout
from services.common.resources import ResourceGraph
from services.fleet.manager import PRUNE_KEEP_MS
from services.fleet.planner import MotionModel


def test_bucketed_and_per_write_tables_offer_the_same_windows_with_fewer_entries():
    graph = ResourceGraph.from_layout(load_layout("default"))
    model = MotionModel(graph)
    small = {"ROBOTS": 12, "PLAN_STEPS": 30, "REPLANS_PER_S": 3, "DURATION_S": 60}
    with patch.multiple(bench, **small):
        per_write = bench.run(graph, model, 1)
        bucketed = bench.run(graph, model, 5000)
    assert per_write["pruned_ms"] == bucketed["pruned_ms"] == 60_000
    resources = sorted(graph.conflicts)
    since = per_write["pruned_ms"] - PRUNE_KEEP_MS
    assert bench._same_from(per_write["table"], bucketed["table"], since, resources)
    a, b = per_write["sizes"], bucketed["sizes"]
    assert a["owners"] == b["owners"] == 12
    assert b["writes_pending"] * 3 < a["writes_pending"]
    assert a["intervals"] <= b["intervals"]  # the coarse table forgets up to 5 s later
