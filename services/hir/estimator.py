"""Human intention recognition (HIR): deviation detection, HMM goal estimation, path prediction.

The integrated ("scaled-down") HIR of Petković et al., *Human Intention Recognition for Human
Aware Planning in Integrated Warehouse Systems*, with the HMM motion validation of Petković,
Puljiz, Marković and Hein (RCIM 2019). Pure library (no zenoh), usable on any 2D map given as a
graph of points: a layout's human road graph (:meth:`RoadGraph.from_layout`) or a free-space
grid built from obstacle cells (:meth:`RoadGraph.from_grid`). Coordinates are metres.

* :class:`RoadGraph`: nodes, coordinates, undirected edges weighted by their length, the
  all-pairs distance matrix ``F``, edge blocking, shortest node paths, point-to-graph queries.
* :class:`DeviationDetector`: the paper's allowed-deviation ellipse and 4-cycle rule.
* :class:`IntentionEstimator`: the HMM over goals fed by the motion-validation observation
  ``o`` (Eq. 1); :class:`GoalFilter` is its HMM alone.
* :func:`decide`: the paper's decision rule, giving :class:`PredictedPath` s.
* :class:`HumanIntentionRecognizer` (the paper's PHIR) and :class:`SimpleHIR` (its SHIR
  baseline): one per worker, ``update(x, y)`` every cycle returns a :class:`Prediction`.

Choices made where the paper (or the project notes, ``notes/hir.md``) leaves a point open
-----------------------------------------------------------------------------------------

Distance matrix ``F``
    Exact all-pairs shortest paths by *vertex elimination*: at construction, rounds of an
    independent set of low-degree nodes (degree <= 8) are eliminated, each eliminated node ``v``
    replaced by shortcut edges between every pair of its neighbours (weight ``w(a,v)+w(v,b)``),
    until about 32 nodes remain or a round would remove under 15 % of them. Every computation of
    ``F`` then solves the small core graph (scipy Floyd–Warshall; Dijkstra when it is still
    large) and rebuilds the eliminated rows level by level: ``F[v,t] = min over the neighbours
    a of v of (w(v,a) + F[a,t])``, all in numpy. The elimination plan depends only on the
    topology, so a blocked edge is an infinite weight and every recomputation is a full, fresh
    and exact computation of ``F`` from the current weights. Node indices (:attr:`RoadGraph.ids`)
    follow the elimination order, not the input order. Predecessors are derived from ``F`` on
    demand (the predecessor of ``t`` from ``s`` is the neighbour ``u`` minimising
    ``F[s,u] + w(u,t)``, the lowest index on ties), so :meth:`RoadGraph.path` needs no stored
    predecessor matrix. Edges of zero length are rejected.
Blocking edges
    :meth:`RoadGraph.block_edge` recomputes ``F`` afresh unless the edge lies on no shortest
    path (``F[a,b] < w(a,b)``), when ``F`` cannot change. :meth:`RoadGraph.unblock_edge` is an
    exact incremental update, ``F' = min(F, F[:,a] + w + F[b,:], F[:,b] + w + F[a,:])``.
    Positions are always associated with all edges, blocked or not (a robot blocking an edge
    does not move the walls); only ``F``, paths and :meth:`RoadGraph.neighbors` see the block.
Large graphs
    Above :data:`DENSE_MAX_NODES` nodes ``F`` is never held whole (``n²`` floats: 11 GB for
    the 37,756 walkable cells of ``warehouse-20-40-10-2-2``). Rows are computed when asked for
    (scipy Dijkstra from those sources over the current weights; the graph is undirected, so
    a row is also a column), and the latest :data:`LAZY_ROWS_KEPT` are kept. A change of the
    weights drops only the kept rows it may change (exact, like the dense recomputation, up
    to :data:`_TIE_M`): blocking an edge, the rows of sources with the edge on a shortest
    path (``|F[s,a] - F[s,b]| = w``) whose farther end has no other way in as short;
    unblocking it, those it brings closer to a node (``|F[s,a] - F[s,b]| > w``). Node
    indices then
    follow the input order. :attr:`RoadGraph.distance_matrix` still returns all of ``F``,
    computed in full: only for tests on such graphs.
Walkable space
    On a road graph a point is walkable iff it lies within ``walkable_margin`` of an edge
    segment: 0.5 m for a layout's human graph (half its 1 m node spacing: an aisle, never
    inside a rack). On a :class:`GridGraph` it is walkable iff its cell is free.
Current nearest node
    :meth:`RoadGraph.nearest_node` is the closer endpoint of the nearest edge, so it is never
    across a rack from the worker; on a grid, the node of the worker's cell.
Free-space grids
    :meth:`RoadGraph.from_grid` builds a :class:`GridGraph`: free cells joined to their 16
    neighbours (the 8 adjacent cells and the knight moves; 8 or 32 on request), an edge only
    where every cell its segment touches is free. 8 neighbours make the grid metric octagonal
    (up to 8 % longer than a straight line, its gradient off by up to 22.5 degrees), which
    blurs ``o`` between goals in similar directions; 16 neighbours bring this to 2.7 % and
    about 13 degrees.
Deviation detection (paper, exact)
    Current node = first path node, next node = second; the next node becomes current when the
    worker is less than ``r = 0.25`` m from it (repeatedly within one cycle, so short edges are
    skipped correctly). Inside iff ``|p-f1| + |p-f2| <= |f1-f2| + 2r``. Deviating after 4
    consecutive cycles outside. The alarm is latched: it stays on, wherever the worker walks,
    until a new plan is set with :meth:`DeviationDetector.set_path` and the worker *follows* it,
    meaning the first cycle inside the new plan's allowed area. When the last path node becomes
    current the path is finished and no further deviation is raised (the worker is at its
    destination; the planner gives the next path); reaching the end of a new plan also counts
    as following it. A one-node path is finished at once.
Goals and HMM states
    The states are the given auxiliary goals plus the last node of the worker's path (the
    *original goal*), ``g + 1`` states. If the original goal is one of the auxiliary goals the
    duplicate is merged: that goal's state is the original goal's and there are ``g`` states.
    Throughout, ``g`` is the number of states minus one, as in the paper's ``g + 1`` states: the
    transitions are ``alpha = 0.823`` on the diagonal and ``(1 - alpha) / g`` elsewhere (rows
    sum to 1) and the thresholds of the decision rule use this ``g``. The start belief is
    uniform (the paper's ``1/g`` normalised over the states). A new original goal (a new plan
    ending elsewhere) rebuilds the states and restarts from the uniform belief.
Association vector
    Road graphs: ``d_g(x) = min over the endpoints i of the edge nearest to x of
    (|x - p_i| + F[i, g])``, i.e. ``c`` is one-hot on the better endpoint of the lane the worker
    is on; it does not jump when the nearest *node* changes along a lane. Grids: the same
    minimum over the nodes seen from the worker's cell within 3 cells (straight line through
    free cells only), a local any-angle step that removes most of the grid metric's bias. On
    THÖR-MAGNI (all 214 segments, ``kappa = 6``) top-1 accuracy at 30 % observed is 0.65 with
    the nearest-edge association, 0.67 with the cells seen within 1 cell and 0.71 within 3,
    with 16 neighbours (0.56, 0.63 and 0.67 with 8; straight-line distances give 0.74).
Alternatives and updates
    ``M = 32`` points on the circle of radius ``s = |x_k - x_{k-1}|`` around the previous
    accepted position (angles ``2*pi*i/M``); those outside walkable space are dropped. An update
    is made only after a displacement of at least ``min_step = 0.25`` m from the previous
    accepted position; the new position then becomes the accepted one. With fewer than two
    walkable alternatives the displacement is accepted but no observation is made.
Observation ``o`` (Eq. 1)
    Clipped to [0, 1]. A goal is *neutral* (``o = 0.5``, the mean of ``o`` over random step
    directions in open space) when ``max D = min D`` (span under 1e-9 m), when fewer than two
    alternatives reach it or when it is unreachable from the worker.
Emission
    Default ``exp(kappa * o)`` (computed as ``exp(kappa * (o - 1))``), ``kappa = sharpness``
    (default 6, the value tuned on THÖR-MAGNI); the paper's ``tanh(o)`` is available
    (``emission="tanh"``). If every state's score is 0 the observation is ignored.
Filter
    Default ``"forward"``: the normalised forward (sum-product) filter, a true posterior
    ``p(goal | o_1..o_k)``. ``"viterbi"``: the paper's online "Viterbi", the normalised
    max-product recursion ``delta_k(j) = max_i delta_{k-1}(i) A[i,j] b_j(o_k)`` (``A[i, j]`` is
    the probability of moving from ``i`` to ``j``, not HAIR's transposed indexing).
Decision rule
    The paper's ``0.25g`` is read as ``0.25/g`` (``0.25g`` is 1.0 for g = 4, which every
    difference satisfies): if ``max P - P(original goal) < 0.25/g`` the worker is taken to be
    still heading to the original goal and the one path to it is reported. Otherwise every goal
    with ``P > 0.8/g`` is reported, most probable first; if none is (possible for g <= 4, since
    the largest probability can be as low as ``1/(g+1)``), the most probable goal is. Paths are
    shortest node paths from the worker's current nearest node; unreachable goals are left
    out. Paths are reported only while the worker is deviating.
SHIR (baseline)
    Heading = displacement over the last 5 cycle positions (constant velocity); no heading under
    0.1 m of motion, and then the path is the nearest node alone. From the current nearest node
    the path repeatedly takes the unvisited neighbour whose edge direction deviates least from
    that fixed heading, and stops when none lies within 90 degrees of it or after
    ``lookahead_m = 10`` m. Its :class:`Prediction` has one path whose end node is its goal
    (probability 1); ``original_goal_likely`` is whether that path passes the original goal.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, NamedTuple

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra, floyd_warshall, shortest_path
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from services.common.layout import Layout

NodeId = Hashable
"""A node id: the layout's string ids, or the linear cell index ``row * cols + col`` of a grid."""

Emission = Literal["exp", "tanh"]
GridConnectivity = Literal[8, 16, 32]
FilterMethod = Literal["forward", "viterbi"]

SWITCH_RADIUS_M = 0.25
"""``r``: the next node becomes current within this distance; the ellipse margin."""
OUTSIDE_CYCLES = 4
"""Consecutive cycles outside the allowed area after which a worker is deviating."""
ALPHA = 0.823
"""HMM probability of keeping the same intention from one update to the next (paper)."""
ALTERNATIVES = 32
"""Alternative positions on the circle around the previous accepted position (HAIR)."""
MIN_STEP_M = 0.25
"""Displacement from the previous accepted position that triggers an HMM update."""
SHARPNESS = 6.0
"""Default ``kappa`` of the ``exp(kappa * o)`` emission (tuned on THÖR-MAGNI, see evaluation)."""
ORIGINAL_GOAL_MARGIN = 0.25
"""The original goal is still likely if its probability is within ``0.25/g`` of the largest."""
REPORT_THRESHOLD = 0.8
"""Goals with probability above ``0.8/g`` get a predicted path."""
GRID_CONNECTIVITY: GridConnectivity = 16
"""Default neighbourhood of :class:`GridGraph` (8, 16 or 32)."""
GRID_ASSOCIATION_CELLS = 3
"""A grid position is associated with the nodes it sees within this many cells."""
LAYOUT_WALKABLE_MARGIN_M = 0.5
"""Walkable space of a layout's human graph: within this distance of one of its edges."""
SHIR_HISTORY = 5
SHIR_MIN_MOTION_M = 0.1
SHIR_LOOKAHEAD_M = 10.0

_NEUTRAL_OBSERVATION = 0.5
_MIN_SPAN_M = 1e-9
_MAX_ELIMINATED_DEGREE = 8
_CORE_NODES = 32
_MIN_ELIMINATED_SHARE = 0.15
_DENSE_CORE_MAX = 300
_BRUTE_FORCE_EDGES = 1024
DENSE_MAX_NODES = 8192
"""Largest graph that holds the whole matrix ``F`` (8192 nodes: 512 MB); larger graphs (an
imported warehouse's floor: tens of thousands of nodes, where ``F`` would take gigabytes)
compute rows of ``F`` on demand (see *Large graphs* in the module docstring)."""
_TIE_M = 1e-9
"""Two path lengths this close (metres) are a tie: another way into a node as short as the
blocked edge leaves its distance as it was (float sums along two paths may differ in the
last bits)."""
LAZY_ROWS_KEPT = 256
"""Rows of ``F`` a large graph keeps (least recently used first out)."""


# --------------------------------------------------------------------------- distance matrix


@dataclass(frozen=True, slots=True)
class _Level:
    """One round of vertex elimination (see the module docstring, *Distance matrix*).

    The level's nodes are ordered kept-first; ``kept`` of them go on to the next level.
    ``neighbour_pos[k, j]`` is the position (in the next level's final order) of the ``j``-th
    neighbour of the ``k``-th eliminated node and ``neighbour_edge[k, j]`` the id of the edge
    to it in this level's edge list (the padding points at an infinite sentinel weight). The
    next level's edge weights are ``minimum.reduceat(concat(w[direct], w[pair_a] + w[pair_b])
    [contribution_order], group_starts)``.
    """

    size: int
    kept: int
    neighbour_pos: np.ndarray
    neighbour_edge: np.ndarray
    direct: np.ndarray
    pair_a: np.ndarray
    pair_b: np.ndarray
    contribution_order: np.ndarray
    group_starts: np.ndarray


def _independent_set(n: int, edges: np.ndarray, eligible: np.ndarray) -> np.ndarray:
    """A maximal independent set among ``eligible`` nodes, lowest degree first (vectorised)."""
    degree = np.bincount(edges.ravel(), minlength=n)
    priority = degree.astype(np.int64) * n + np.arange(n)
    never = np.iinfo(np.int64).max
    a, b = edges[:, 0], edges[:, 1]
    candidate = eligible.copy()
    chosen = np.zeros(n, dtype=bool)
    while candidate.any():
        p = np.where(candidate, priority, never)
        lowest_neighbour = np.full(n, never)
        np.minimum.at(lowest_neighbour, a, p[b])
        np.minimum.at(lowest_neighbour, b, p[a])
        pick = candidate & (p < lowest_neighbour)
        chosen |= pick
        candidate &= ~pick
        candidate[b[pick[a]]] = False
        candidate[a[pick[b]]] = False
    return chosen


@dataclass(frozen=True, slots=True)
class _Round:
    """One elimination round, in the level's local node indices.

    ``neighbour`` holds kept-node ranks (indices of the next level); ``next_edges`` are the next
    level's edges, ``(m', 2)`` with ``a < b``, numbered like its weights.
    """

    kept_nodes: np.ndarray
    eliminated_nodes: np.ndarray
    neighbour: np.ndarray
    neighbour_edge: np.ndarray
    direct: np.ndarray
    pair_a: np.ndarray
    pair_b: np.ndarray
    contribution_order: np.ndarray
    group_starts: np.ndarray
    next_edges: np.ndarray


def _eliminate(n: int, edges: np.ndarray) -> _Round | None:
    """One elimination round on ``n`` nodes; None when it would not pay."""
    if n <= _CORE_NODES:
        return None
    m = len(edges)
    degree = np.bincount(edges.ravel(), minlength=n)
    eliminated = _independent_set(n, edges, degree <= _MAX_ELIMINATED_DEGREE)
    count = int(eliminated.sum())
    if count < _MIN_ELIMINATED_SHARE * n:
        return None
    kept = ~eliminated
    n_kept = n - count
    rank = np.cumsum(kept) - 1
    elim_rank = np.full(n, -1)
    elim_rank[eliminated] = np.arange(count)
    ends = np.concatenate([edges[:, 0], edges[:, 1]])
    others = np.concatenate([edges[:, 1], edges[:, 0]])
    edge_ids = np.concatenate([np.arange(m), np.arange(m)])
    incident = eliminated[ends]
    rows = elim_rank[ends[incident]]
    by_row = np.argsort(rows, kind="stable")
    rows, others, edge_ids = rows[by_row], others[incident][by_row], edge_ids[incident][by_row]
    counts = np.bincount(rows, minlength=count)
    width = max(1, int(counts.max()))
    slot = np.arange(len(rows)) - (np.cumsum(counts) - counts)[rows]
    neighbour = np.zeros((count, width), dtype=np.intp)
    neighbour_edge = np.full((count, width), m, dtype=np.intp)
    neighbour[rows, slot] = rank[others]
    neighbour_edge[rows, slot] = edge_ids
    first, second = np.triu_indices(width, 1)
    valid = second[None, :] < counts[:, None]
    pair_ends = np.stack([neighbour[:, first][valid], neighbour[:, second][valid]], axis=1)
    direct = np.flatnonzero(kept[edges[:, 0]] & kept[edges[:, 1]])
    targets = np.vstack([np.sort(rank[edges[direct]], axis=1), np.sort(pair_ends, axis=1)])
    keys = targets[:, 0] * n_kept + targets[:, 1]
    order = np.argsort(keys, kind="stable")
    unique_keys, starts = np.unique(keys[order], return_index=True)
    return _Round(
        kept_nodes=np.flatnonzero(kept),
        eliminated_nodes=np.flatnonzero(eliminated),
        neighbour=neighbour,
        neighbour_edge=neighbour_edge,
        direct=direct,
        pair_a=neighbour_edge[:, first][valid],
        pair_b=neighbour_edge[:, second][valid],
        contribution_order=order,
        group_starts=starts,
        next_edges=np.stack([unique_keys // n_kept, unique_keys % n_kept], axis=1),
    )


class _DistancePlan:
    """The vertex-elimination plan of one topology and its evaluation for given edge weights.

    ``position[i]`` is where input node ``i`` lands in the order of the computed matrix.
    """

    def __init__(self, n: int, edges: np.ndarray) -> None:
        rounds: list[_Round] = []
        level_edges, size = edges, n
        while (elimination := _eliminate(size, level_edges)) is not None:
            rounds.append(elimination)
            level_edges, size = elimination.next_edges, len(elimination.kept_nodes)
        self.size = n
        self.core_size = size
        self.core_edges = level_edges
        position = np.arange(size)
        levels: list[_Level] = []
        for elimination in reversed(rounds):
            kept, eliminated = elimination.kept_nodes, elimination.eliminated_nodes
            level_size = len(kept) + len(eliminated)
            levels.append(
                _Level(
                    size=level_size,
                    kept=len(kept),
                    neighbour_pos=position[elimination.neighbour],
                    neighbour_edge=elimination.neighbour_edge,
                    direct=elimination.direct,
                    pair_a=elimination.pair_a,
                    pair_b=elimination.pair_b,
                    contribution_order=elimination.contribution_order,
                    group_starts=elimination.group_starts,
                )
            )
            outer = np.empty(level_size, dtype=np.intp)
            outer[kept] = position
            outer[eliminated] = len(kept) + np.arange(len(eliminated))
            position = outer
        self.levels = tuple(reversed(levels))  # the input graph's level first
        self.position = position

    def distances(self, weights: np.ndarray) -> np.ndarray:
        """``F`` for these input edge weights (``inf`` = blocked), in :attr:`position` order."""
        level_weights = [weights]
        for level in self.levels:
            w = level_weights[-1]
            if len(level.group_starts) == 0:
                level_weights.append(np.empty(0))
                continue
            values = np.concatenate([w[level.direct], w[level.pair_a] + w[level.pair_b]])
            reduced = np.minimum.reduceat(values[level.contribution_order], level.group_starts)
            level_weights.append(reduced)
        result = np.empty((self.size, self.size))
        result[: self.core_size, : self.core_size] = self._core(level_weights[-1])
        for level, w in zip(reversed(self.levels), reversed(level_weights[:-1]), strict=True):
            kept, size = level.kept, level.size
            hop = np.append(w, np.inf)[level.neighbour_edge]
            pos = level.neighbour_pos
            core = result[:kept, :kept]
            rows = core[pos[:, 0]] + hop[:, 0, None]
            for j in range(1, pos.shape[1]):
                np.minimum(rows, core[pos[:, j]] + hop[:, j, None], out=rows)
            result[kept:size, :kept] = rows
            result[:kept, kept:size] = rows.T
            to_eliminated = result[:kept, kept:size]
            block = to_eliminated[pos[:, 0]] + hop[:, 0, None]
            for j in range(1, pos.shape[1]):
                np.minimum(block, to_eliminated[pos[:, j]] + hop[:, j, None], out=block)
            np.fill_diagonal(block, 0.0)
            result[kept:size, kept:size] = block
        return result

    def _core(self, weights: np.ndarray) -> np.ndarray:
        n, edges = self.core_size, self.core_edges
        if n <= _DENSE_CORE_MAX:
            dense = np.full((n, n), np.inf)
            dense[edges[:, 0], edges[:, 1]] = weights
            dense[edges[:, 1], edges[:, 0]] = weights
            np.fill_diagonal(dense, 0.0)
            return floyd_warshall(dense, directed=False)
        finite = np.isfinite(weights)
        a, b = edges[finite, 0], edges[finite, 1]
        sparse = csr_matrix((weights[finite], (a, b)), shape=(n, n))
        return shortest_path(sparse, method="D", directed=False)


# --------------------------------------------------------------------------- road graph

_GRID_MOVES: dict[int, tuple[tuple[int, int], ...]] = {
    8: ((0, 1), (1, 0), (1, 1), (1, -1)),
    16: ((0, 1), (1, 0), (1, 1), (1, -1), (1, 2), (2, 1), (1, -2), (2, -1)),
    32: (
        *((0, 1), (1, 0), (1, 1), (1, -1), (1, 2), (2, 1), (1, -2), (2, -1)),
        *((1, 3), (3, 1), (1, -3), (3, -1), (2, 3), (3, 2), (2, -3), (3, -2)),
    ),
}
"""Grid moves (row, col) per connectivity, one of each opposite pair."""


def _cells_crossed(dr: int, dc: int) -> list[tuple[int, int]]:
    """Cells between the centres of cell (0, 0) and cell (dr, dc) that the segment touches.

    A cell counts when the segment meets its closed square, so passing exactly through a corner
    needs both cells at that corner.
    """
    crossed = []
    for orow in range(min(0, dr), max(0, dr) + 1):
        for ocol in range(min(0, dc), max(0, dc) + 1):
            if (orow, ocol) in ((0, 0), (dr, dc)):
                continue
            # slab test of the segment (0.5, 0.5) -> (0.5 + dc, 0.5 + dr) against the square
            low, high = 0.0, 1.0
            for start, delta, cell in ((0.5, dc, ocol), (0.5, dr, orow)):
                if delta == 0:
                    if not cell - 1e-9 <= start <= cell + 1 + 1e-9:
                        low, high = 1.0, 0.0
                    continue
                t1, t2 = sorted(((cell - 1e-9 - start) / delta, (cell + 1 + 1e-9 - start) / delta))
                low, high = max(low, t1), min(high, t2)
            if low <= high:
                crossed.append((orow, ocol))
    return crossed


def _clear_moves(free: np.ndarray, r: np.ndarray, c: np.ndarray, dr: int, dc: int) -> np.ndarray:
    """Which free cells ``(r, c)`` see cell ``(r + dr, c + dc)`` across free cells only."""
    rows, cols = free.shape
    clear = np.ones(len(r), dtype=bool)
    for orow, ocol in ((dr, dc), *_cells_crossed(dr, dc)):
        rr, cc = r + orow, c + ocol
        inside = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
        clear &= inside
        clear[inside] &= free[rr[inside], cc[inside]]
    return clear


class RoadGraph:
    """An undirected graph of points in the plane, edges weighted by their length (metres).

    Holds the all-pairs distance matrix ``F`` (:attr:`distance_matrix`), kept exact as edges
    are blocked and unblocked, and answers point queries (nearest edge, walkability, travel
    distances). Node indices follow an internal order: use :attr:`index` and :attr:`ids`.
    """

    def __init__(
        self,
        ids: Sequence[NodeId],
        xy: Sequence[tuple[float, float]] | np.ndarray,
        edges: Iterable[tuple[NodeId, NodeId]],
        *,
        walkable_margin: float,
    ) -> None:
        """Build from node ids, their ``(x, y)`` and edges between ids.

        Duplicate edges and self-loops are dropped; an edge of zero length, an unknown id or a
        graph without edges raises :class:`ValueError`.
        """
        points = np.asarray(xy, dtype=float).reshape(-1, 2)
        if len(points) != len(ids):
            raise ValueError(f"{len(ids)} node ids but {len(points)} coordinates")
        given_index = {node: i for i, node in enumerate(ids)}
        if len(given_index) != len(ids):
            raise ValueError("node ids must be unique")
        pairs: set[tuple[int, int]] = set()
        for a, b in edges:
            if a not in given_index or b not in given_index:
                raise ValueError(f"edge ({a!r}, {b!r}) names an unknown node")
            i, j = given_index[a], given_index[b]
            if i != j:
                pairs.add((min(i, j), max(i, j)))
        if not pairs:
            raise ValueError("a road graph needs at least one edge")
        given_edges = np.array(sorted(pairs), dtype=np.intp)
        lengths = np.hypot(*(points[given_edges[:, 0]] - points[given_edges[:, 1]]).T)
        if np.any(lengths <= 0.0):
            k = int(np.argmin(lengths))
            a, b = ids[given_edges[k, 0]], ids[given_edges[k, 1]]
            raise ValueError(f"edge ({a!r}, {b!r}) has zero length")
        self._lazy = len(ids) > DENSE_MAX_NODES
        self._plan = None if self._lazy else _DistancePlan(len(ids), given_edges)
        position = np.arange(len(ids)) if self._plan is None else self._plan.position
        order = np.argsort(position)
        self.ids: tuple[NodeId, ...] = tuple(ids[i] for i in order)
        """Node ids by internal index."""
        self.index: dict[NodeId, int] = {node: k for k, node in enumerate(self.ids)}
        """Internal index of each node id."""
        self.xy: np.ndarray = points[order]
        """``(n, 2)`` node coordinates by internal index (read-only)."""
        self.xy.flags.writeable = False
        self.edges: np.ndarray = position[given_edges]
        """``(m, 2)`` edge end indices (internal); edge ``k`` of :attr:`lengths`."""
        self.edges.flags.writeable = False
        self.lengths: np.ndarray = lengths
        """``(m,)`` edge lengths in metres."""
        self.lengths.flags.writeable = False
        self.walkable_margin = float(walkable_margin)
        """A point is walkable iff it is within this distance of an edge."""
        self.version = 0
        """Incremented every time :attr:`distance_matrix` changes."""
        self._edge_id = {(int(min(a, b)), int(max(a, b))): k for k, (a, b) in enumerate(self.edges)}
        self._blocked = np.zeros(len(lengths), dtype=bool)
        self._neighbour, self._neighbour_edge = self._neighbour_table()
        # Large graphs: per node, its (neighbour, edge) pairs as Python ints, in neighbour
        # order, for the walk down a row (see _path_down).
        padding = len(self.lengths)
        self._adjacent: list[list[tuple[int, int]]] = (
            [
                [(o, e) for o, e in zip(others, edges, strict=True) if e != padding]
                for others, edges in zip(
                    self._neighbour.tolist(), self._neighbour_edge.tolist(), strict=True
                )
            ]
            if self._lazy
            else []
        )
        self._segments = self._segment_geometry()
        self._kept_rows: dict[int, np.ndarray] = {}  # large graphs: source -> row of F
        self._sparse: csr_matrix | None = None  # large graphs: current weights, for Dijkstra
        self._matrix = np.empty((0, 0)) if self._lazy else self._compute()

    @classmethod
    def from_layout(
        cls, layout: Layout, *, walkable_margin: float = LAYOUT_WALKABLE_MARGIN_M
    ) -> RoadGraph:
        """The human walkable graph of a layout (``human_nodes`` / ``human_edges``)."""
        ids = list(layout.human_nodes)
        xy = [(layout.nodes[n].x, layout.nodes[n].y) for n in ids]
        return cls(ids, xy, layout.human_edges, walkable_margin=walkable_margin)

    @classmethod
    def from_grid(
        cls,
        free_mask: np.ndarray,
        cell_size: float,
        origin: tuple[float, float] = (0.0, 0.0),
        *,
        connectivity: GridConnectivity = GRID_CONNECTIVITY,
        association_cells: int = GRID_ASSOCIATION_CELLS,
    ) -> GridGraph:
        """The graph of the free cells of an occupancy grid: a :class:`GridGraph`."""
        return GridGraph(
            free_mask,
            cell_size,
            origin,
            connectivity=connectivity,
            association_cells=association_cells,
        )

    # -- distances and paths

    @property
    def distance_matrix(self) -> np.ndarray:
        """``F``: ``(n, n)`` shortest-path distances (m), ``inf`` if unreachable; read-only.

        On a large graph (module docstring) this computes the whole of ``F`` each time.
        """
        if self._lazy:
            full = self._dijkstra(np.arange(len(self.ids)))
            full.flags.writeable = False
            return full
        return self._matrix

    @property
    def large(self) -> bool:
        """Whether rows of ``F`` are computed on demand (module docstring, *Large graphs*)."""
        return self._lazy

    def distance(self, a: NodeId, b: NodeId) -> float:
        """Shortest-path distance from ``a`` to ``b`` in metres (``inf`` when unreachable).

        A large graph reads it off ``b``'s row when that one is kept and ``a``'s is not (the
        graph is undirected): a worker's goal rows are kept, the rows of the nodes the
        worker passes would each cost a Dijkstra."""
        i, j = self.index[a], self.index[b]
        if self._lazy and j in self._kept_rows and i not in self._kept_rows:
            return float(self._row(j)[i])
        return float(self._row(i)[j])

    def recompute(self) -> np.ndarray:
        """Compute ``F`` afresh from the current (un)blocked edges; returns it."""
        if self._lazy:
            self._forget()
            return self.distance_matrix
        self._matrix = self._compute()
        self.version += 1
        return self._matrix

    @property
    def blocked_edges(self) -> frozenset[tuple[NodeId, NodeId]]:
        """The blocked edges, as ``(a, b)`` id pairs."""
        return frozenset(
            (self.ids[a], self.ids[b]) for a, b in self.edges[np.flatnonzero(self._blocked)]
        )

    def block_edge(self, a: NodeId, b: NodeId) -> None:
        """Remove edge ``a``-``b`` from the shortest paths (a robot stands on it); no-op if done.

        ``F`` is recomputed afresh unless the edge lies on no shortest path.
        """
        k = self._edge(a, b)
        if self._blocked[k]:
            return
        self._blocked[k] = True
        i, j = self.edges[k]
        if self._lazy:
            self._forget_rows(lambda row: self._blocking_changes(row, k))
            return
        if self._matrix[i, j] < self.lengths[k]:
            return  # the edge lies on no shortest path: F is unchanged
        self.recompute()

    def unblock_edge(self, a: NodeId, b: NodeId) -> None:
        """Put edge ``a``-``b`` back; ``F`` is updated incrementally (exact); no-op if free."""
        k = self._edge(a, b)
        if not self._blocked[k]:
            return
        self._blocked[k] = False
        if self._lazy:
            # A kept row stays exact if the edge shortens no path from its source: when
            # |F[s,i] - F[s,j]| <= w, a path through it is no shorter than one without
            # (triangle inequality); both infinite: still unreachable.
            i, j = self.edges[k]
            w = self.lengths[k]
            self._forget_rows(
                lambda row: (
                    bool(np.isfinite(row[i]) or np.isfinite(row[j]))
                    and not abs(row[i] - row[j]) <= w
                )
            )
            return
        i, j = self.edges[k]
        w = self.lengths[k]
        f = self._matrix
        via = np.minimum((f[i][:, None] + w) + f[j][None, :], (f[j][:, None] + w) + f[i][None, :])
        self._matrix = np.minimum(f, via)
        self._matrix.flags.writeable = False
        self.version += 1

    def predecessors(self, source: NodeId) -> np.ndarray:
        """Predecessor of every node on a shortest path from ``source`` (-1: none), from ``F``."""
        s = self.index[source]
        row = self._row(s)
        hop = np.append(self._weights(), np.inf)[self._neighbour_edge]
        best = np.argmin(row[self._neighbour] + hop, axis=1)
        pred = self._neighbour[np.arange(len(row)), best]
        pred[~np.isfinite(row)] = -1
        pred[s] = -1
        return pred

    def path(self, a: NodeId, b: NodeId) -> list[NodeId]:
        """Shortest node path from ``a`` to ``b``, both included; ValueError if unreachable.

        A large graph walks it downhill from ``a`` on ``b``'s row (see :meth:`_path_down`)."""
        i, j = self.index[a], self.index[b]
        if self._lazy:
            return self._path_down(i, j)
        if not np.isfinite(self._row(i)[j]):
            raise ValueError(f"no path from {a!r} to {b!r}")
        pred = self.predecessors(a)
        nodes = [j]
        while nodes[-1] != i:
            if len(nodes) > len(self.ids):
                raise RuntimeError(f"predecessor cycle between {a!r} and {b!r}")
            nodes.append(int(pred[nodes[-1]]))
        return [self.ids[k] for k in reversed(nodes)]

    def _path_down(self, i: int, j: int) -> list[NodeId]:
        """Large graphs: the shortest path from ``i`` to ``j`` read off ``j``'s row of ``F``,
        each step to the neighbour over a free edge that minimises edge length plus its
        distance to ``j`` (the first such in neighbour order).

        For a worker's predicted paths ``j`` is a goal, whose row is kept, so a path costs a
        walk along it; read off ``i``'s row (a Dijkstra from every node the worker passes,
        then the predecessors of all 38k nodes) it had been half of intention recognition's
        time at 800 robots. Where shortest paths tie the two may pick different ones."""
        a, b = self.ids[i], self.ids[j]
        row = self._row(j)
        if not np.isfinite(row[i]):
            raise ValueError(f"no path from {a!r} to {b!r}")
        # Python ints and floats in the walk: numpy scalars, indexed and added one by one,
        # had made a path on the large map cost 2.7 ms (0.78 ms now; a quarter of intention
        # recognition's time at 800 robots); a blocked edge weighs inf, so it is never the
        # strictly shortest way down.
        weights, adjacent = self._weights(), self._adjacent
        nodes, here, limit = [i], i, len(self.ids)
        while here != j:
            best, best_d = -1, math.inf
            for other, via in adjacent[here]:
                d = weights.item(via) + row.item(other)
                if d < best_d:
                    best, best_d = other, d
            if best < 0 or len(nodes) > limit:
                raise RuntimeError(f"no way down from {a!r} to {b!r}")
            nodes.append(best)
            here = best
        return [self.ids[k] for k in nodes]

    def neighbors(self, node: NodeId) -> list[NodeId]:
        """Nodes joined to ``node`` by an edge that is not blocked."""
        i = self.index[node]
        free = ~np.append(self._blocked, True)[self._neighbour_edge[i]]
        return [self.ids[k] for k in self._neighbour[i][free]]

    # -- point queries

    def nearest_edges(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For ``(k, 2)`` points: the index of the nearest edge segment and the distance to it."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        px, py = points[:, :1], points[:, 1:]
        seg = self._segments
        rows = np.arange(len(points))
        if seg.tree is None:
            # only edges that can be nearest to a point of the batch's bounding circle
            centre = points.mean(axis=0)
            spread = float(np.hypot(*(points - centre).T).max())
            to_centre = _segment_distances2(
                centre[0], centre[1], seg.sx, seg.sy, seg.dx, seg.dy, seg.inv_length2
            )
            reach = float(np.sqrt(to_centre.min())) + 2.0 * spread + 1e-9
            near = np.flatnonzero(to_centre <= reach * reach)
            dist2 = _segment_distances2(
                px,
                py,
                seg.sx[near],
                seg.sy[near],
                seg.dx[near],
                seg.dy[near],
                seg.inv_length2[near],
            )
            best = np.argmin(dist2, axis=1)
            return near[best], np.sqrt(dist2[rows, best])
        bound, _ = seg.tree.query(points)
        groups = seg.tree.query_ball_point(points, bound + seg.half_max + 1e-9)
        width = max(len(g) for g in groups)
        candidates = np.zeros((len(points), width), dtype=np.intp)
        for row, group in enumerate(groups):
            candidates[row, : len(group)] = group
            candidates[row, len(group) :] = group[0]
        dist2 = _segment_distances2(
            px,
            py,
            seg.sx[candidates],
            seg.sy[candidates],
            seg.dx[candidates],
            seg.dy[candidates],
            seg.inv_length2[candidates],
        )
        best = np.argmin(dist2, axis=1)
        return candidates[rows, best], np.sqrt(dist2[rows, best])

    def walkable(self, points: np.ndarray) -> np.ndarray:
        """Whether each of ``(k, 2)`` points lies within :attr:`walkable_margin` of an edge."""
        return self.nearest_edges(points)[1] <= self.walkable_margin

    def travel_distances(self, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """``(k, len(targets))`` distances from points to target nodes (internal indices).

        ``d(x, t) = min over the endpoints i of the edge nearest to x of (|x - p_i| + F[i, t])``.
        """
        return self.walkable_and_distances(points, targets)[1]

    def walkable_and_distances(
        self, points: np.ndarray, targets: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`walkable` and :meth:`travel_distances` of the same points in one pass."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        edges, gaps = self.nearest_edges(points)
        first, second = self.edges[edges, 0], self.edges[edges, 1]
        to_first, to_second = self._gather(targets, np.stack([first, second]))
        via_first = np.hypot(*(points - self.xy[first]).T)[:, None] + to_first
        via_second = np.hypot(*(points - self.xy[second]).T)[:, None] + to_second
        return gaps <= self.walkable_margin, np.minimum(via_first, via_second)

    def nearest_node(self, x: float, y: float) -> NodeId:
        """The closer endpoint of the edge nearest to ``(x, y)`` (never across a wall)."""
        point = np.array([[x, y]])
        edge = int(self.nearest_edges(point)[0][0])
        ends = self.edges[edge]
        gaps = np.hypot(*(self.xy[ends] - point).T)
        return self.ids[int(ends[int(np.argmin(gaps))])]

    # -- internals

    def _edge(self, a: NodeId, b: NodeId) -> int:
        i, j = self.index[a], self.index[b]
        try:
            return self._edge_id[min(i, j), max(i, j)]
        except KeyError:
            raise KeyError(f"no edge between {a!r} and {b!r}") from None

    def _weights(self) -> np.ndarray:
        return np.where(self._blocked, np.inf, self.lengths)

    def _row(self, source: int) -> np.ndarray:
        """Row ``source`` of ``F`` (read-only)."""
        if not self._lazy:
            return self._matrix[source]
        return self._kept([source])[0]

    def _gather(self, targets: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        """``F[nodes, t]`` for every target ``t``: shape ``nodes.shape + (len(targets),)``.

        A large graph indexes each target's row as it is kept; stacking the rows into
        :meth:`_columns` first copied the whole rows (38k nodes at 800 robots) for the few
        nodes read off them, each update of each worker."""
        if not self._lazy:
            return self._columns(targets)[nodes]
        targets = np.asarray(targets, dtype=np.intp).reshape(-1)
        kept = self._kept(targets)
        if not kept:
            return np.empty((*np.shape(nodes), 0))
        return np.stack([row[nodes] for row in kept], axis=-1)

    def _columns(self, targets: np.ndarray) -> np.ndarray:
        """``F[:, targets]``: ``(n, len(targets))``."""
        if not self._lazy:
            return self._matrix[:, targets]
        return self._rows(np.asarray(targets, dtype=np.intp).reshape(-1)).T

    def _rows(self, sources: np.ndarray) -> np.ndarray:
        """Large graphs: rows ``sources`` of ``F``, from the kept ones or computed now."""
        rows = self._kept(sources)
        return np.stack(rows) if rows else np.empty((0, len(self.ids)))

    def _kept(self, sources: Sequence[int] | np.ndarray) -> list[np.ndarray]:
        """Large graphs: rows ``sources`` of ``F`` (read-only, not copied), from the kept
        ones or computed now; the most recently used are kept."""
        kept = self._kept_rows
        missing = sorted({int(s) for s in sources if int(s) not in kept})
        if missing:
            for source, row in zip(missing, self._dijkstra(np.array(missing)), strict=True):
                row.flags.writeable = False
                kept[source] = row
        rows = []
        for source in sources:
            row = kept.pop(int(source))
            kept[int(source)] = row  # most recently used last
            rows.append(row)
        while len(kept) > max(LAZY_ROWS_KEPT, len(sources)):
            kept.pop(next(iter(kept)))
        return rows

    def _dijkstra(self, sources: np.ndarray) -> np.ndarray:
        if self._sparse is None:
            free = ~self._blocked
            a, b = self.edges[free, 0], self.edges[free, 1]
            n = len(self.ids)
            self._sparse = csr_matrix((self.lengths[free], (a, b)), shape=(n, n))
        return np.atleast_2d(dijkstra(self._sparse, directed=False, indices=sources))

    def _blocking_changes(self, row: np.ndarray, edge: int) -> bool:
        """Whether blocking ``edge`` (just marked blocked) changes ``row`` of ``F``.

        It does not if the edge lies on no shortest path from the row's source
        (``|F[s,a] - F[s,b]| < w``; both infinite: unreachable either way), nor if the
        farther end has another way in just as short (on a grid most ends do: shortest paths
        tie everywhere): its distance stays, and so does every distance through it.
        """
        i, j = self.edges[edge]
        if not np.isfinite(row[i]):
            return False
        if abs(row[i] - row[j]) < self.lengths[edge]:
            return False
        far = j if row[j] > row[i] else i
        reach = row[far] + _TIE_M
        padding, lengths, blocked = len(self.lengths), self.lengths, self._blocked
        for other, via in zip(self._neighbour[far], self._neighbour_edge[far], strict=True):
            if via != padding and not blocked[via] and row[other] + lengths[via] <= reach:
                return False
        return True

    def _forget(self) -> None:
        """Large graphs: the weights changed; drop every kept row."""
        self._forget_rows(lambda _row: True)

    def _forget_rows(self, changed: Callable[[np.ndarray], bool]) -> None:
        """Large graphs: the weights changed; drop the kept rows for which ``changed``.

        (Dropping every row at each change, as before, made intention recognition at 800
        robots spend a third of its time in Dijkstra: robots stopping on and leaving the
        walkway change its weights many times a second, and most changes alter no row of
        the workers' goals.)"""
        kept = self._kept_rows
        for source in [s for s, row in kept.items() if changed(row)]:
            del kept[source]
        self._sparse = None
        self.version += 1

    def _compute(self) -> np.ndarray:
        """Fresh ``F`` from the current weights (the plan numbers edges like :attr:`edges`)."""
        assert self._plan is not None
        matrix = self._plan.distances(self._weights())
        matrix.flags.writeable = False
        return matrix

    def _neighbour_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Padded ``(n, max degree)`` neighbour indices and edge ids (padding: edge ``m``)."""
        n, m = len(self.ids), len(self.lengths)
        ends = np.concatenate([self.edges[:, 0], self.edges[:, 1]])
        others = np.concatenate([self.edges[:, 1], self.edges[:, 0]])
        edge_ids = np.concatenate([np.arange(m), np.arange(m)])
        order = np.lexsort((others, ends))
        ends, others, edge_ids = ends[order], others[order], edge_ids[order]
        counts = np.bincount(ends, minlength=n)
        slot = np.arange(len(ends)) - (np.cumsum(counts) - counts)[ends]
        width = max(1, int(counts.max()))
        neighbour = np.zeros((n, width), dtype=np.intp)
        neighbour_edge = np.full((n, width), m, dtype=np.intp)
        neighbour[ends, slot] = others
        neighbour_edge[ends, slot] = edge_ids
        return neighbour, neighbour_edge

    def _segment_geometry(self) -> _Segments:
        start = self.xy[self.edges[:, 0]]
        delta = self.xy[self.edges[:, 1]] - start
        large = len(self.lengths) > _BRUTE_FORCE_EDGES
        return _Segments(
            sx=start[:, 0],
            sy=start[:, 1],
            dx=delta[:, 0],
            dy=delta[:, 1],
            inv_length2=1.0 / self.lengths**2,
            tree=cKDTree(start + 0.5 * delta) if large else None,
            half_max=0.5 * float(self.lengths.max()),
        )


@dataclass(frozen=True, slots=True)
class _Segments:
    """Edge segments for point queries: start, direction, ``1/length^2``, a midpoint tree."""

    sx: np.ndarray
    sy: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    inv_length2: np.ndarray
    tree: cKDTree | None
    half_max: float


def _segment_distances2(
    px: np.ndarray,
    py: np.ndarray,
    sx: np.ndarray,
    sy: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    inv_length2: np.ndarray,
) -> np.ndarray:
    """Squared distances from points ``(k, 1)`` to segments (broadcast to ``(k, c)``)."""
    rx, ry = px - sx, py - sy
    t = np.clip((rx * dx + ry * dy) * inv_length2, 0.0, 1.0)
    ox, oy = rx - t * dx, ry - t * dy
    return ox * ox + oy * oy


class GridGraph(RoadGraph):
    """A :class:`RoadGraph` of the free cells of an occupancy grid, with grid point queries.

    ``free_mask[row, col]`` is True for a free cell; row 0 is the bottom row (smallest y) and
    cell ``(row, col)`` has its centre at ``origin + ((col + 0.5) * cell_size,
    (row + 0.5) * cell_size)``. Node ids are ``row * cols + col``. ``connectivity`` 8 joins the
    8 neighbours, 16 adds the knight moves ``(1, 2)`` and 32 adds ``(1, 3)`` and ``(2, 3)``; an
    edge needs every cell its segment touches to be free (no corner cutting).

    Point queries use the cells: a point is walkable iff its cell is free, and its travel
    distance to a target is ``min over the nodes i seen from its cell of (|x - p_i| + F[i, t])``,
    the nodes *seen* being those within ``association_cells`` cells of the cell whose straight
    line from the cell centre crosses only free cells. This local any-angle step keeps the
    distances and their gradient close to straight lines in open space, which the grid metric
    alone (octagonal for 8 neighbours) is not.
    """

    def __init__(
        self,
        free_mask: np.ndarray,
        cell_size: float,
        origin: tuple[float, float] = (0.0, 0.0),
        *,
        connectivity: GridConnectivity = GRID_CONNECTIVITY,
        association_cells: int = GRID_ASSOCIATION_CELLS,
    ) -> None:
        free = np.array(free_mask, dtype=bool)
        if free.ndim != 2:
            raise ValueError("free_mask must be a 2D array")
        if connectivity not in _GRID_MOVES:
            raise ValueError(f"connectivity must be one of {sorted(_GRID_MOVES)}")
        cols = free.shape[1]
        r, c = np.nonzero(free)
        xy = np.stack([origin[0] + (c + 0.5) * cell_size, origin[1] + (r + 0.5) * cell_size], 1)
        edge_list = []
        for dr, dc in _GRID_MOVES[connectivity]:
            clear = _clear_moves(free, r, c, dr, dc)
            edge_list.append(
                np.stack([r[clear] * cols + c[clear], (r[clear] + dr) * cols + c[clear] + dc], 1)
            )
        edges = np.vstack(edge_list)
        ids = (r * cols + c).tolist()
        super().__init__(ids, xy, map(tuple, edges.tolist()), walkable_margin=0.5 * cell_size)
        self.free: np.ndarray = free
        """The free mask the graph was built from (read-only)."""
        self.free.flags.writeable = False
        self.cell_size = float(cell_size)
        self.origin = (float(origin[0]), float(origin[1]))
        self._node_of_cell = np.full(free.shape, -1, dtype=np.intp)
        own = np.array([self.index[i] for i in ids], dtype=np.intp)
        self._node_of_cell[r, c] = own
        self._node_tree = cKDTree(self.xy)
        self._seen = self._seen_table(r, c, own, association_cells)

    def walkable(self, points: np.ndarray) -> np.ndarray:
        """Whether each of ``(k, 2)`` points lies in a free cell."""
        return self._cell_nodes(points) >= 0

    def walkable_and_distances(
        self, points: np.ndarray, targets: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Free-cell test and travel distances (class docstring) of the same points."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        nodes = self._cell_nodes(points)
        walkable = nodes >= 0
        if not walkable.all():
            nodes[~walkable] = self._node_tree.query(points[~walkable])[1]
        seen = self._seen[nodes]
        gaps = np.hypot(*(self.xy[seen] - points[:, None, :]).transpose(2, 0, 1))
        return walkable, (gaps[..., None] + self._gather(targets, seen)).min(axis=1)

    def nearest_node(self, x: float, y: float) -> NodeId:
        """The node of the cell of ``(x, y)`` if free, else the nearest node."""
        node = int(self._cell_nodes(np.array([[x, y]]))[0])
        if node < 0:
            node = int(self._node_tree.query([x, y])[1])
        return self.ids[node]

    def _cell_nodes(self, points: np.ndarray) -> np.ndarray:
        """Node index of the cell of each point; -1 for obstacle cells and outside the grid."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        cell = np.floor((points - np.array(self.origin)) / self.cell_size).astype(np.intp)
        col, row = cell[:, 0], cell[:, 1]
        rows, cols = self.free.shape
        inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
        nodes = np.full(len(points), -1, dtype=np.intp)
        nodes[inside] = self._node_of_cell[row[inside], col[inside]]
        return nodes

    def _seen_table(self, r: np.ndarray, c: np.ndarray, own: np.ndarray, reach: int) -> np.ndarray:
        """``(n, K)`` nodes seen from each node's cell (padded with the node itself)."""
        offsets = [
            (dr, dc)
            for dr in range(-reach, reach + 1)
            for dc in range(-reach, reach + 1)
            if dr * dr + dc * dc <= reach * reach
        ]
        table = np.empty((len(self.ids), len(offsets)), dtype=np.intp)
        for k, (dr, dc) in enumerate(offsets):
            seen = own.copy()
            clear = _clear_moves(self.free, r, c, dr, dc)
            seen[clear] = self._node_of_cell[r[clear] + dr, c[clear] + dc]
            table[own, k] = seen
        return table


# --------------------------------------------------------------------------- deviation


class DeviationDetector:
    """The paper's deviation detection for one worker following a node path."""

    def __init__(
        self,
        graph: RoadGraph,
        path: Sequence[NodeId] = (),
        *,
        switch_radius: float = SWITCH_RADIUS_M,
        outside_cycles: int = OUTSIDE_CYCLES,
    ) -> None:
        self.graph = graph
        self.switch_radius = switch_radius
        self.outside_cycles = outside_cycles
        self.deviating = False
        """On after ``outside_cycles`` cycles outside; latched until a new plan is followed."""
        self.outside_count = 0
        """Consecutive cycles outside the allowed area so far."""
        self._path: list[NodeId] = []
        self._step = 0
        self._awaiting_follow = False
        if path:
            self.set_path(path)

    @property
    def path(self) -> tuple[NodeId, ...]:
        """The path being followed."""
        return tuple(self._path)

    @property
    def current(self) -> NodeId | None:
        """The current node (None before a path is set)."""
        return self._path[self._step] if self._path else None

    @property
    def next(self) -> NodeId | None:
        """The next node (None when the path is finished)."""
        return self._path[self._step + 1] if self._step + 1 < len(self._path) else None

    @property
    def finished(self) -> bool:
        """Whether the last path node has become current (or no path is set)."""
        return self.next is None

    def set_path(self, nodes: Sequence[NodeId]) -> None:
        """Follow a new (or newly accepted) plan; an alarm clears once the worker follows it."""
        if not nodes:
            raise ValueError("a path needs at least one node")
        unknown = [node for node in nodes if node not in self.graph.index]
        if unknown:
            raise KeyError(f"path node {unknown[0]!r} is not in the graph")
        self._path = list(nodes)
        self._step = 0
        self.outside_count = 0
        self._awaiting_follow = self.deviating

    def inside(self, x: float, y: float) -> bool:
        """Whether ``(x, y)`` is in the allowed area of the current and next node."""
        if self.next is None:
            return True
        f1 = self.graph.xy[self.graph.index[self.current]]
        f2 = self.graph.xy[self.graph.index[self.next]]
        p = np.array([x, y])
        focal = float(np.hypot(*(f2 - f1)))
        return np.hypot(*(p - f1)) + np.hypot(*(p - f2)) <= focal + 2 * self.switch_radius

    def update(self, x: float, y: float) -> bool:
        """One cycle at worker position ``(x, y)``; returns whether the worker is deviating."""
        if not self._path:
            return self.deviating
        while self.next is not None:
            nxt = self.graph.xy[self.graph.index[self.next]]
            if np.hypot(x - nxt[0], y - nxt[1]) >= self.switch_radius:
                break
            self._step += 1
        if self.finished:  # at the destination: the alarm clears if it was for this plan
            here = self.graph.xy[self.graph.index[self.current]]
            near = np.hypot(x - here[0], y - here[1]) < self.switch_radius
            if self._awaiting_follow and near:
                self.deviating = self._awaiting_follow = False
            return self.deviating
        if self.inside(x, y):
            self.outside_count = 0
            if self._awaiting_follow:
                self.deviating = self._awaiting_follow = False
        else:
            self.outside_count += 1
            if self.outside_count >= self.outside_cycles:
                self.deviating = True
        return self.deviating


# --------------------------------------------------------------------------- HMM


class GoalFilter:
    """The HMM over goals: transitions, emission scores and the online filter."""

    def __init__(
        self,
        n_states: int,
        *,
        alpha: float = ALPHA,
        emission: Emission = "exp",
        sharpness: float = SHARPNESS,
        method: FilterMethod = "forward",
    ) -> None:
        if n_states < 1:
            raise ValueError("the HMM needs at least one state")
        if emission not in ("exp", "tanh"):
            raise ValueError(f"unknown emission {emission!r}")
        if method not in ("forward", "viterbi"):
            raise ValueError(f"unknown filter method {method!r}")
        self.emission = emission
        self.sharpness = sharpness
        self.method = method
        off = (1.0 - alpha) / (n_states - 1) if n_states > 1 else 0.0
        self.transition: np.ndarray = np.full((n_states, n_states), off)
        """``A[i, j]``: probability of intention ``j`` after ``i``; ``alpha`` on the diagonal."""
        np.fill_diagonal(self.transition, alpha if n_states > 1 else 1.0)
        self.belief: np.ndarray = np.full(n_states, 1.0 / n_states)
        """The current normalised state probabilities."""

    def reset(self) -> None:
        """Back to the uniform start belief."""
        self.belief = np.full(len(self.belief), 1.0 / len(self.belief))

    def scores(self, observation: np.ndarray) -> np.ndarray:
        """Emission score of each state for an observation vector ``o``."""
        if self.emission == "tanh":
            return np.tanh(observation)
        return np.exp(self.sharpness * (observation - 1.0))

    def step(self, observation: np.ndarray) -> bool:
        """Fold one observation into the belief; False (belief kept) if every score is 0."""
        if self.method == "forward":
            predicted = self.transition.T @ self.belief
        else:
            predicted = (self.belief[:, None] * self.transition).max(axis=0)
        posterior = predicted * self.scores(observation)
        total = float(posterior.sum())
        if not (total > 0.0 and np.isfinite(total)):
            return False
        self.belief = posterior / total
        return True


def observation_vector(d: np.ndarray, alternatives: np.ndarray) -> np.ndarray:
    """Eq. 1: ``o = (max D - d) / (max D - min D)`` per goal, clipped to [0, 1].

    ``d``: ``(g,)`` distances from the new position; ``alternatives``: ``(M, g)`` distances from
    the alternative positions. A goal is neutral (0.5) when fewer than two alternatives reach
    it, when it is unreachable from the new position, or when ``max D - min D`` is under 1e-9.
    """
    finite = np.isfinite(alternatives)
    hi = np.where(finite, alternatives, -np.inf).max(axis=0, initial=-np.inf)
    lo = np.where(finite, alternatives, np.inf).min(axis=0, initial=np.inf)
    span = hi - lo
    usable = (finite.sum(axis=0) >= 2) & np.isfinite(d) & (span > _MIN_SPAN_M)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = (hi - d) / span
    return np.where(usable, np.clip(ratio, 0.0, 1.0), _NEUTRAL_OBSERVATION)


class IntentionEstimator:
    """HMM motion validation over goal nodes for one worker (see the module docstring)."""

    def __init__(
        self,
        graph: RoadGraph,
        goals: Sequence[NodeId],
        *,
        original_goal: NodeId | None = None,
        alternatives: int = ALTERNATIVES,
        min_step: float = MIN_STEP_M,
        alpha: float = ALPHA,
        emission: Emission = "exp",
        sharpness: float = SHARPNESS,
        method: FilterMethod = "forward",
    ) -> None:
        self.graph = graph
        self.goals: tuple[NodeId, ...] = tuple(dict.fromkeys(goals))
        """The auxiliary goals (duplicates dropped)."""
        self.min_step = min_step
        self._filter_options = {
            "alpha": alpha,
            "emission": emission,
            "sharpness": sharpness,
            "method": method,
        }
        angles = 2.0 * np.pi * np.arange(alternatives) / alternatives
        self._circle = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        self._anchor: np.ndarray | None = None
        self._original_goal: NodeId | None = None
        self._build_states(original_goal)

    @property
    def states(self) -> tuple[NodeId, ...]:
        """The goal node of each HMM state: the auxiliary goals, then the original goal."""
        return self._states

    @property
    def original_goal(self) -> NodeId | None:
        """The last node of the worker's path (None if the worker has no path)."""
        return self._original_goal

    @property
    def filter(self) -> GoalFilter:
        """The HMM (its ``belief`` is ordered as :attr:`states`)."""
        return self._filter

    def set_original_goal(self, goal: NodeId | None) -> None:
        """A plan ending at ``goal``: rebuild the states (uniform belief) if the goal changed."""
        if goal != self._original_goal:
            self._build_states(goal)

    def reset(self) -> None:
        """Uniform belief and no previous position."""
        self._filter.reset()
        self._anchor = None

    def observe(self, x: float, y: float) -> np.ndarray | None:
        """The observation vector of the move to ``(x, y)``, or None when there is none.

        None when the displacement from the previous accepted position is under
        ``min_step`` (the position is not accepted), on the first position, or with fewer than
        two walkable alternatives (the position is accepted).
        """
        here = np.array([x, y], dtype=float)
        anchor = self._anchor
        if anchor is None:
            self._anchor = here
            return None
        step = float(np.hypot(*(here - anchor)))
        if step < self.min_step:
            return None
        self._anchor = here
        points = np.vstack([here, anchor + step * self._circle])
        walkable, distances = self.graph.walkable_and_distances(points, self._targets)
        alternatives = distances[1:][walkable[1:]]
        if len(alternatives) < 2:
            return None
        return observation_vector(distances[0], alternatives)

    def update(self, x: float, y: float) -> bool:
        """Observe the worker at ``(x, y)``; returns whether the belief was updated."""
        observation = self.observe(x, y)
        return observation is not None and self._filter.step(observation)

    def probabilities(self) -> dict[NodeId, float]:
        """The probability of each goal (states order)."""
        return {goal: float(p) for goal, p in zip(self._states, self._filter.belief, strict=True)}

    def _build_states(self, original_goal: NodeId | None) -> None:
        self._original_goal = original_goal
        states = list(self.goals)
        if original_goal is not None and original_goal not in states:
            states.append(original_goal)
        if not states:
            raise ValueError("the estimator needs at least one goal")
        self._states = tuple(states)
        self._targets = np.array([self.graph.index[g] for g in states], dtype=np.intp)
        self._filter = GoalFilter(len(states), **self._filter_options)


# --------------------------------------------------------------------------- decision


class PredictedPath(NamedTuple):
    """A goal the worker may be heading to, the node path to it and its probability."""

    goal: NodeId
    nodes: tuple[NodeId, ...]
    probability: float


@dataclass(frozen=True, slots=True)
class Prediction:
    """What HIR reports for one worker in one cycle.

    ``paths`` is empty while the worker is not deviating.
    """

    deviating: bool
    probabilities: dict[NodeId, float]
    original_goal_likely: bool
    paths: list[PredictedPath]


def original_goal_likely(
    probabilities: Mapping[NodeId, float], original_goal: NodeId | None
) -> bool:
    """Whether ``max P - P(original goal) < 0.25/g`` (g = number of states - 1)."""
    if original_goal is None:
        return False
    g = max(1, len(probabilities) - 1)
    return max(probabilities.values()) - probabilities[original_goal] < ORIGINAL_GOAL_MARGIN / g


def decide(
    probabilities: Mapping[NodeId, float],
    original_goal: NodeId | None,
    graph: RoadGraph,
    start: NodeId,
) -> tuple[bool, list[PredictedPath]]:
    """The paper's decision rule: (original goal still likely, the paths to report).

    ``g`` = number of states - 1. Original goal likely iff ``max P - P(original) < 0.25/g``:
    then the path to it alone. Otherwise the paths to every goal with ``P > 0.8/g`` (the most
    probable goal if none), most probable first, from ``start``; unreachable goals left out.
    """
    likely = original_goal_likely(probabilities, original_goal)
    if likely:
        chosen = [original_goal]
    else:
        g = max(1, len(probabilities) - 1)
        ranked = sorted(probabilities, key=lambda goal: -probabilities[goal])
        chosen = [goal for goal in ranked if probabilities[goal] > REPORT_THRESHOLD / g]
        chosen = chosen or ranked[:1]
    paths = [
        PredictedPath(goal, tuple(graph.path(start, goal)), float(probabilities[goal]))
        for goal in chosen
        if np.isfinite(graph.distance(start, goal))
    ]
    return likely, paths


class HumanIntentionRecognizer:
    """The paper's HIR (PHIR) for one worker: deviation detection, HMM, decision rule."""

    def __init__(
        self,
        graph: RoadGraph,
        goals: Sequence[NodeId],
        path: Sequence[NodeId],
        *,
        switch_radius: float = SWITCH_RADIUS_M,
        outside_cycles: int = OUTSIDE_CYCLES,
        alternatives: int = ALTERNATIVES,
        min_step: float = MIN_STEP_M,
        alpha: float = ALPHA,
        emission: Emission = "exp",
        sharpness: float = SHARPNESS,
        method: FilterMethod = "forward",
    ) -> None:
        if not path:
            raise ValueError("the worker needs a path")
        self.graph = graph
        self.detector = DeviationDetector(
            graph, path, switch_radius=switch_radius, outside_cycles=outside_cycles
        )
        self.estimator = IntentionEstimator(
            graph,
            goals,
            original_goal=path[-1],
            alternatives=alternatives,
            min_step=min_step,
            alpha=alpha,
            emission=emission,
            sharpness=sharpness,
            method=method,
        )

    def set_path(self, nodes: Sequence[NodeId]) -> None:
        """A new or accepted plan for the worker."""
        self.detector.set_path(nodes)
        self.estimator.set_original_goal(nodes[-1])

    def update(self, x: float, y: float) -> Prediction:
        """One cycle at worker position ``(x, y)``."""
        deviating = self.detector.update(x, y)
        self.estimator.update(x, y)
        probabilities = self.estimator.probabilities()
        original = self.estimator.original_goal
        if not deviating:
            return Prediction(
                False, probabilities, original_goal_likely(probabilities, original), []
            )
        start = self.graph.nearest_node(x, y)
        likely, paths = decide(probabilities, original, self.graph, start)
        return Prediction(True, probabilities, likely, paths)


class SimpleHIR:
    """The paper's SHIR baseline: the straightest road-node path along the current heading."""

    def __init__(
        self,
        graph: RoadGraph,
        path: Sequence[NodeId],
        *,
        switch_radius: float = SWITCH_RADIUS_M,
        outside_cycles: int = OUTSIDE_CYCLES,
        history: int = SHIR_HISTORY,
        lookahead_m: float = SHIR_LOOKAHEAD_M,
    ) -> None:
        self.graph = graph
        self.lookahead_m = lookahead_m
        self.detector = DeviationDetector(
            graph, path, switch_radius=switch_radius, outside_cycles=outside_cycles
        )
        self._positions: deque[tuple[float, float]] = deque(maxlen=history)

    def set_path(self, nodes: Sequence[NodeId]) -> None:
        """A new or accepted plan for the worker."""
        self.detector.set_path(nodes)

    def heading(self) -> np.ndarray | None:
        """Displacement over the remembered positions, or None under 0.1 m of motion."""
        if len(self._positions) < 2:
            return None
        motion = np.subtract(self._positions[-1], self._positions[0])
        return motion if np.hypot(*motion) >= SHIR_MIN_MOTION_M else None

    def predict_path(self, x: float, y: float, heading: np.ndarray | None) -> list[NodeId]:
        """The node path from the nearest node that turns least away from ``heading``."""
        node = self.graph.nearest_node(x, y)
        nodes = [node]
        if heading is None:
            return nodes
        direction = np.asarray(heading, dtype=float) / np.hypot(*heading)
        visited = {node}
        length = 0.0
        while length < self.lookahead_m:
            here = self.graph.xy[self.graph.index[node]]
            best, best_cos, best_len = None, 0.0, 0.0
            for other in self.graph.neighbors(node):
                if other in visited:
                    continue
                edge = self.graph.xy[self.graph.index[other]] - here
                edge_len = float(np.hypot(*edge))
                cos = float(edge @ direction) / edge_len
                if cos > best_cos:
                    best, best_cos, best_len = other, cos, edge_len
            if best is None:
                break
            nodes.append(best)
            visited.add(best)
            node, length = best, length + best_len
        return nodes

    def update(self, x: float, y: float) -> Prediction:
        """One cycle at worker position ``(x, y)``."""
        self._positions.append((x, y))
        deviating = self.detector.update(x, y)
        nodes = self.predict_path(x, y, self.heading())
        end = nodes[-1]
        original = self.detector.path[-1] if self.detector.path else None
        paths = [PredictedPath(end, tuple(nodes), 1.0)] if deviating else []
        return Prediction(deviating, {end: 1.0}, original in nodes, paths)
