"""Speed of human intention recognition: the distance matrix ``F`` and one estimator update.

On the shipped ``default`` layout's human graph (235 nodes, 342 edges):

* ``distance_matrix_ms``: median time of a fresh all-pairs computation of ``F``
  (:meth:`~services.hir.estimator.RoadGraph.recompute`, the vertex-elimination evaluation; its
  plan, built once per topology when the graph is made, is reported as ``plan_build_ms``);
* ``networkx_ms``: median of ``networkx.all_pairs_dijkstra_path_length`` on the same graph in
  the same run, and ``speedup`` = networkx / ours; ``scipy_dijkstra_ms`` (scipy's all-pairs
  Dijkstra) for reference;
* ``incremental_ms``: median of :meth:`~services.hir.estimator.RoadGraph.unblock_edge`, the
  exact incremental update after one edge comes back (``block_ms``: blocking it, a fresh
  recomputation); every result is checked against scipy;
* ``update_p95_ms``: 95th percentile of one
  :meth:`~services.hir.estimator.IntentionEstimator.update` for one worker walking the layout at
  0.3 m per call, 5 walks (nearly every call makes an HMM update); ``hir_update_p95_ms`` the
  same for the whole :class:`~services.hir.estimator.HumanIntentionRecognizer` (deviation
  detection, HMM and, while deviating, the decision rule with its paths).

Run: ``python -m benchmarks hir`` (or ``python -m benchmarks.hir``); writes
``benchmarks/results/hir.json``. Targets: ``F`` in at most 1 ms, at least 10x networkx, an
update p95 of at most 0.5 ms.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from typing import Any

import networkx as nx
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from benchmarks.common import calibrate, write_result
from services.common.layout import load_layout
from services.hir.estimator import HumanIntentionRecognizer, IntentionEstimator, RoadGraph

NAME = "hir"
TARGET_MATRIX_MS = 1.0
TARGET_SPEEDUP = 10.0
TARGET_UPDATE_P95_MS = 0.5
REPEATS = 300
NETWORKX_REPEATS = 15
STEP_M = 0.3
WALKS = 5


def _times_ms(action: Callable[[], object], repeats: int) -> np.ndarray:
    """Wall times of ``repeats`` calls, in ms (after one warm-up call)."""
    action()
    times = np.empty(repeats)
    for k in range(repeats):
        start = time.perf_counter()
        action()
        times[k] = time.perf_counter() - start
    return times * 1000.0


def _scipy_matrix(graph: RoadGraph) -> np.ndarray:
    """``F`` of the graph's free edges by scipy's all-pairs Dijkstra (the reference)."""
    blocked = {frozenset(pair) for pair in graph.blocked_edges}
    free = np.array(
        [frozenset((graph.ids[a], graph.ids[b])) not in blocked for a, b in graph.edges]
    )
    a, b, w = graph.edges[free, 0], graph.edges[free, 1], graph.lengths[free]
    n = len(graph.ids)
    sparse = csr_matrix((np.r_[w, w], (np.r_[a, b], np.r_[b, a])), shape=(n, n))
    return shortest_path(sparse, method="D", directed=False)


def _walk(graph: RoadGraph, nodes: list[str]) -> np.ndarray:
    """Points every ``STEP_M`` along a node path."""
    xy = np.array([graph.xy[graph.index[n]] for n in nodes])
    lengths = np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
    at = np.arange(0.0, lengths[-1], STEP_M)
    return np.stack([np.interp(at, lengths, xy[:, 0]), np.interp(at, lengths, xy[:, 1])], 1)


def _quantiles(ms: np.ndarray) -> dict[str, float]:
    return {
        "p50": round(float(np.percentile(ms, 50)), 4),
        "p95": round(float(np.percentile(ms, 95)), 4),
        "max": round(float(ms.max()), 4),
    }


def main() -> dict[str, Any]:
    """Measure every figure of the module docstring; returns the result document."""
    before = calibrate()
    layout = load_layout("default")
    start = time.perf_counter()
    graph = RoadGraph.from_layout(layout)
    plan_ms = (time.perf_counter() - start) * 1000.0
    reference = _scipy_matrix(graph)
    assert np.allclose(graph.recompute(), reference), "F differs from scipy"
    gc.collect()
    matrix_ms = _times_ms(graph.recompute, REPEATS)
    scipy_ms = _times_ms(lambda: _scipy_matrix(graph), 50)
    human = layout.human_graph()
    networkx_ms = _times_ms(
        lambda: dict(nx.all_pairs_dijkstra_path_length(human, weight="length")), NETWORKX_REPEATS
    )
    edge = layout.human_edges[len(layout.human_edges) // 2]
    block_ms, unblock_ms = np.empty(REPEATS), np.empty(REPEATS)
    for k in range(REPEATS):
        start = time.perf_counter()
        graph.block_edge(*edge)
        middle = time.perf_counter()
        graph.unblock_edge(*edge)
        block_ms[k], unblock_ms[k] = middle - start, time.perf_counter() - middle
    block_ms, unblock_ms = block_ms * 1000.0, unblock_ms * 1000.0
    graph.block_edge(*edge)
    assert np.allclose(graph.distance_matrix, _scipy_matrix(graph)), "blocked F differs"
    graph.unblock_edge(*edge)
    assert np.allclose(graph.distance_matrix, reference), "unblocked F differs"

    goals = list(layout.human_goals)
    route = graph.path(goals[0], goals[3]) + graph.path(goals[3], goals[1])[1:]
    points = _walk(graph, route)
    planned = graph.path(goals[0], goals[2])  # the recogniser's worker walks elsewhere: deviates
    update_ms, hir_ms, deviating = [], [], 0
    for _ in range(WALKS):
        estimator = IntentionEstimator(graph, goals, original_goal=route[-1])
        recognizer = HumanIntentionRecognizer(graph, goals, planned)
        gc.collect()
        for k, (x, y) in enumerate(points):
            start = time.perf_counter()
            estimator.update(float(x), float(y))
            middle = time.perf_counter()
            prediction = recognizer.update(float(x), float(y))
            end = time.perf_counter()
            if k:  # the first call only sets the start position
                update_ms.append(middle - start)
                hir_ms.append(end - middle)
            deviating += prediction.deviating
    update_ms = np.array(update_ms) * 1000.0
    hir_ms = np.array(hir_ms) * 1000.0
    after = calibrate()

    matrix = float(np.median(matrix_ms))
    networkx = float(np.median(networkx_ms))
    speedup = networkx / matrix
    update_p95 = float(np.percentile(update_ms, 95))
    met = {
        "distance_matrix": matrix <= TARGET_MATRIX_MS,
        "speedup": speedup >= TARGET_SPEEDUP,
        "update_p95": update_p95 <= TARGET_UPDATE_P95_MS,
    }
    for name, ok in met.items():
        print(f"target {name}: {'met' if ok else 'NOT met'}")
    print(
        f"F {matrix:.3f} ms (networkx {networkx:.1f} ms, {speedup:.0f}x; scipy Dijkstra "
        f"{np.median(scipy_ms):.2f} ms), unblock {np.median(unblock_ms):.3f} ms, "
        f"update p95 {update_p95:.3f} ms"
    )
    verdict = "all targets met" if all(met.values()) else "targets NOT all met"
    return {
        "summary": (
            f"F {matrix:.3f} ms, {speedup:.0f}x networkx, update p95 {update_p95:.3f} ms: {verdict}"
        ),
        "distance_matrix_ms": round(matrix, 4),
        "networkx_ms": round(networkx, 3),
        "speedup": round(speedup, 1),
        "update_p95_ms": round(update_p95, 4),
        "incremental_ms": round(float(np.median(unblock_ms)), 4),
        "block_ms": round(float(np.median(block_ms)), 4),
        "scipy_dijkstra_ms": round(float(np.median(scipy_ms)), 4),
        "plan_build_ms": round(plan_ms, 3),
        "hir_update_p95_ms": round(float(np.percentile(hir_ms, 95)), 4),
        "distributions_ms": {
            "distance_matrix": _quantiles(matrix_ms),
            "update": _quantiles(update_ms),
            "hir_update": _quantiles(hir_ms),
        },
        "targets": {
            "distance_matrix_ms": TARGET_MATRIX_MS,
            "speedup": TARGET_SPEEDUP,
            "update_p95_ms": TARGET_UPDATE_P95_MS,
            "met": met,
        },
        "graph": {"nodes": len(graph.ids), "edges": len(graph.lengths)},
        "walk": {
            "points": len(points),
            "walks": WALKS,
            "step_m": STEP_M,
            "hir_deviating_cycles": deviating,
        },
        "baseline": {"calibration": before, "calibration_after": after},
    }


if __name__ == "__main__":
    write_result(NAME, main())
