"""Goal-distance tables for large layouts: scipy's Dijkstra and a bounded cache.

The planner's :class:`~services.fleet.planner.MotionModel` computes the driving distance
from every node to a goal (its A* heuristic; the fleet manager's travel-cost assignment uses
the same tables) with a pure-Python Dijkstra and keeps every table forever. On an imported
warehouse (55k nodes, 16k racks) one table takes 0.2-0.5 s and about 5 MB, and every order
for a new rack asks for a new one: the fleet manager's memory grows without bound and its
cycle stalls. :class:`FastMotionModel` answers the same question (same lanes, same lengths,
same "nodes that can reach the goal" keys) with scipy's compiled Dijkstra and keeps only the
``kept`` most recently used tables.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from services.common.resources import ResourceGraph
from services.fleet.planner import MotionModel

DISTANCE_TABLES_KEPT = 64
"""Goal-distance tables kept (least recently used first out): about 300 MB on a 55k-node
layout, all of them on the shipped one."""


class FastMotionModel(MotionModel):
    """A :class:`MotionModel` whose :meth:`distances` uses scipy and a bounded LRU cache."""

    def __init__(
        self,
        graph: ResourceGraph,
        *,
        slow_speed: float = 0.5,
        quantum_ms: int = 1,
        kept: int = DISTANCE_TABLES_KEPT,
    ) -> None:
        super().__init__(graph, slow_speed=slow_speed, quantum_ms=quantum_ms)
        self.kept = max(1, kept)
        self._ids = list(self.neighbors)
        self._index = {node: i for i, node in enumerate(self._ids)}
        # The planner relaxes dist[next] = dist[node] + length for (next, lane) in
        # neighbors[node], starting at the goal: the same directed edges, the shortest lane
        # where two join the same pair.
        weights: dict[tuple[int, int], float] = {}
        for node, moves in self.neighbors.items():
            i = self._index[node]
            for nxt, lane in moves:
                key = (i, self._index[nxt])
                weights[key] = min(weights.get(key, np.inf), self.lengths[lane])
        n = len(self._ids)
        rows = np.array([k[0] for k in weights], dtype=np.int64)
        cols = np.array([k[1] for k in weights], dtype=np.int64)
        self._matrix = csr_matrix((list(weights.values()), (rows, cols)), shape=(n, n))
        self._tables: OrderedDict[str, dict[str, float]] = OrderedDict()
        self.computed = 0
        """Tables computed so far (cache misses)."""

    def distances(self, goal: str) -> dict[str, float]:
        """Graph distance in metres from every node that can reach ``goal`` (cached, LRU)."""
        found = self._tables.get(goal)
        if found is not None:
            self._tables.move_to_end(goal)
            return found
        row = dijkstra(self._matrix, directed=True, indices=self._index[goal])
        reached = np.flatnonzero(np.isfinite(row))
        ids = self._ids
        found = dict(zip([ids[i] for i in reached], row[reached].tolist(), strict=True))
        found[goal] = 0.0
        self._tables[goal] = found
        self.computed += 1
        while len(self._tables) > self.kept:
            self._tables.popitem(last=False)
        return found
