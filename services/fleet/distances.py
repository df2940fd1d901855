"""Goal-distance tables for large layouts: scipy's Dijkstra and a bounded cache.

The planner's :class:`~services.fleet.planner.MotionModel` computes the driving distance
from every node to a goal (its A* heuristic; the fleet manager's travel-cost assignment uses
the same tables) with a pure-Python Dijkstra and keeps every table forever. On an imported
warehouse (55k nodes, 16k racks) one table takes 0.2-0.5 s and about 5 MB, and every order
for a new rack asks for a new one: the fleet manager's memory grows without bound and its
cycle stalls. :class:`FastMotionModel` answers the same question (same lanes, same lengths,
same "nodes that can reach the goal" keys) with scipy's compiled Dijkstra and keeps only the
``kept`` most recently used tables, each a :class:`DistanceTable`: one array of floats over
the graph's nodes rather than a dict (0.47 MB instead of 3.2 MB on that layout, measured by
``benchmarks/distance_tables.py``, so that the bound is small as well as finite: 64 dict
tables had grown the fleet's memory by 180 MB). A lookup costs about twice a dict's.
"""

from __future__ import annotations

import math
from array import array
from collections import OrderedDict
from collections.abc import Collection, Iterator, Mapping, Sequence

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from services.common.resources import ResourceGraph
from services.fleet.planner import MotionModel

DISTANCE_TABLES_KEPT = 128
"""Goal-distance tables kept (least recently used first out): about 60 MB on a 55k-node
layout, all of them on the shipped one."""


class DistanceTable(Mapping[str, float]):
    """The distance in metres to one goal from every node that can reach it, read like the
    dict :meth:`MotionModel.distances` returns (``get``, ``[]``, ``in``, iteration in node
    order), stored as one float array over the graph's node index shared by all tables:
    ``inf`` marks a node that cannot reach the goal (not a key)."""

    __slots__ = ("_ids", "_index", "_len", "_row")

    def __init__(self, index: dict[str, int], ids: list[str], row: np.ndarray) -> None:
        self._index, self._ids = index, ids
        self._row = array("d", np.asarray(row, dtype=np.float64).tobytes())
        self._len = int(np.count_nonzero(np.isfinite(row)))

    def get(self, node: str, default: float | None = None) -> float | None:  # type: ignore[override]
        """The distance from ``node``, or ``default`` when it cannot reach the goal."""
        i = self._index.get(node)
        if i is None:
            return default
        d = self._row[i]
        return default if d == math.inf else d

    def __getitem__(self, node: str) -> float:
        d = self.get(node)
        if d is None:
            raise KeyError(node)
        return d

    def __contains__(self, node: object) -> bool:
        return isinstance(node, str) and self.get(node) is not None

    def __iter__(self) -> Iterator[str]:
        ids, inf = self._ids, math.inf
        return (ids[i] for i, d in enumerate(self._row) if d != inf)

    def __len__(self) -> int:
        return self._len

    def nearest(self, count: int, excluded: Collection[str]) -> list[str] | None:
        """The ``count`` nodes nearest the goal, by distance then id, that can reach it and
        are not ``excluded``; None when fewer can. (Sorting every node of a large map by its
        distance, as :meth:`FleetManager._evade_one` did, took 40 ms per evading robot.)"""
        if count <= 0:
            return []
        row = np.frombuffer(self._row, dtype=np.float64).copy()
        index = self._index
        for node in excluded:
            i = index.get(node)
            if i is not None:
                row[i] = math.inf
        finite = np.flatnonzero(np.isfinite(row))
        if len(finite) < count:
            return None
        values = row[finite]
        kth = np.partition(values, count - 1)[count - 1]
        ids = self._ids
        pool = sorted((float(row[i]), ids[i]) for i in finite[values <= kth])
        return [node for _d, node in pool[:count]]

    @property
    def nbytes(self) -> int:
        """The bytes the table's own array holds."""
        return self._row.itemsize * len(self._row)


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
        self._tables: OrderedDict[str, DistanceTable] = OrderedDict()
        self.computed = 0
        """Tables computed so far (cache misses)."""

    def distance_arrays(self, goal: str) -> tuple[Mapping[str, int], Sequence[float]]:
        """The table of :meth:`distances` as ``(index, row)`` (see
        :meth:`MotionModel.distance_arrays`): the graph's node index and the table's array."""
        table = self.distances(goal)
        return table._index, table._row

    def distances(self, goal: str) -> DistanceTable:
        """Graph distance in metres from every node that can reach ``goal`` (cached, LRU)."""
        found = self._tables.get(goal)
        if found is not None:
            self._tables.move_to_end(goal)
            return found
        row = dijkstra(self._matrix, directed=True, indices=self._index[goal])
        row[self._index[goal]] = 0.0
        found = DistanceTable(self._index, self._ids, row)
        self._tables[goal] = found
        self.computed += 1
        while len(self._tables) > self.kept:
            self._tables.popitem(last=False)
        return found
