"""Shortest paths on a layout's human walkable graph (pure: no zenoh)."""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from services.common.layout import Layout


class HumanRoutes:
    """Shortest walking routes between human-graph nodes, one Dijkstra per source, cached."""

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.nodes: list[str] = list(layout.human_nodes)
        self.index = {n: i for i, n in enumerate(self.nodes)}
        rows, cols, weights = [], [], []
        for a, b in layout.human_edges:
            ia, ib = self.index[a], self.index[b]
            na, nb = layout.nodes[a], layout.nodes[b]
            w = float(np.hypot(na.x - nb.x, na.y - nb.y))
            rows += [ia, ib]
            cols += [ib, ia]
            weights += [w, w]
        n = len(self.nodes)
        self.matrix = csr_matrix((weights, (rows, cols)), shape=(n, n))
        self.xy = np.array([(layout.nodes[v].x, layout.nodes[v].y) for v in self.nodes])
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _from(self, source: str) -> tuple[np.ndarray, np.ndarray]:
        i = self.index[source]
        if i not in self._cache:
            dist, pred = dijkstra(self.matrix, indices=i, return_predecessors=True)
            self._cache[i] = (dist, pred)
        return self._cache[i]

    def path(self, source: str, target: str) -> list[str]:
        """Node ids from ``source`` to ``target`` inclusive; raises ValueError if unreachable."""
        dist, pred = self._from(source)
        j = self.index[target]
        if not np.isfinite(dist[j]):
            raise ValueError(f"no walking route from {source!r} to {target!r}")
        path = [j]
        while path[-1] != self.index[source]:
            path.append(int(pred[path[-1]]))
        return [self.nodes[k] for k in reversed(path)]

    def distance(self, source: str, target: str) -> float:
        """Walking distance in metres (inf when unreachable)."""
        return float(self._from(source)[0][self.index[target]])

    def nearest(self, x: float, y: float) -> str:
        """The human-graph node nearest to (x, y)."""
        d = (self.xy[:, 0] - x) ** 2 + (self.xy[:, 1] - y) ** 2
        return self.nodes[int(np.argmin(d))]
