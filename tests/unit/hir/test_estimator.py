"""The HIR library: distance matrix, deviation detection, HMM, decision rule, SHIR, grids."""

from __future__ import annotations

import math
from itertools import pairwise

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from services.common.layout import load_layout
from services.hir.estimator import (
    ALPHA,
    DeviationDetector,
    GoalFilter,
    GridGraph,
    HumanIntentionRecognizer,
    IntentionEstimator,
    RoadGraph,
    SimpleHIR,
    decide,
    observation_vector,
    original_goal_likely,
)

LAYOUT = load_layout("default")
SW, SE, NW, NE = LAYOUT.human_goals  # the four corners of the human graph
WEST, SOUTH = LAYOUT.nodes[SW].x, LAYOUT.nodes[SW].y
EAST, NORTH = LAYOUT.nodes[NE].x, LAYOUT.nodes[NE].y
MIDDLE = (WEST + EAST) / 2  # the middle aisle


@pytest.fixture(scope="module")
def warehouse() -> RoadGraph:
    return RoadGraph.from_layout(LAYOUT)


def corridor(length: int = 10) -> RoadGraph:
    """Nodes c0..c{length} at (i, 0) in a row, plus a side branch b5 at (5, 1) off c5."""
    ids = [f"c{i}" for i in range(length + 1)] + ["b5"]
    xy = [(float(i), 0.0) for i in range(length + 1)] + [(5.0, 1.0)]
    edges = [(f"c{i}", f"c{i + 1}") for i in range(length)] + [("c5", "b5")]
    return RoadGraph(ids, xy, edges, walkable_margin=0.5)


def walk(graph: RoadGraph, nodes: list, step: float = 0.3) -> np.ndarray:
    """Points every ``step`` metres along a node path."""
    xy = np.array([graph.xy[graph.index[n]] for n in nodes])
    lengths = np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
    at = np.arange(0.0, lengths[-1] + 1e-9, step)
    return np.stack([np.interp(at, lengths, xy[:, 0]), np.interp(at, lengths, xy[:, 1])], 1)


def reference_matrix(graph: RoadGraph) -> np.ndarray:
    """scipy's all-pairs Dijkstra over the graph's unblocked edges (internal indices)."""
    blocked = {frozenset(pair) for pair in graph.blocked_edges}
    keep = [
        k
        for k, (a, b) in enumerate(graph.edges)
        if frozenset((graph.ids[a], graph.ids[b])) not in blocked
    ]
    a, b, w = graph.edges[keep, 0], graph.edges[keep, 1], graph.lengths[keep]
    n = len(graph.ids)
    sparse = csr_matrix((np.r_[w, w], (np.r_[a, b], np.r_[b, a])), shape=(n, n))
    return shortest_path(sparse, directed=False)


def assert_road_path(graph: RoadGraph, nodes: tuple | list, start: object, goal: object) -> None:
    """``nodes`` runs from ``start`` to ``goal`` along free edges and is a shortest path."""
    assert nodes[0] == start and nodes[-1] == goal
    length = 0.0
    for a, b in pairwise(nodes):
        assert b in graph.neighbors(a), f"{a}-{b} is not a free edge"
        length += float(np.hypot(*(graph.xy[graph.index[a]] - graph.xy[graph.index[b]])))
    assert length == pytest.approx(graph.distance(start, goal))


# --------------------------------------------------------------------------- distance matrix


def test_distance_matrix_of_the_default_layout_matches_networkx(warehouse: RoadGraph) -> None:
    assert len(warehouse.ids) == 235 and len(warehouse.lengths) == 342
    expected = dict(nx.all_pairs_dijkstra_path_length(LAYOUT.human_graph(), weight="length"))
    for a in (SW, NE, *LAYOUT.entries):
        for b, dist in expected[a].items():
            assert warehouse.distance(a, b) == pytest.approx(dist)


def test_path_is_a_shortest_road_path(warehouse: RoadGraph) -> None:
    assert_road_path(warehouse, warehouse.path(SW, NE), SW, NE)
    assert warehouse.path(SE, SE) == [SE]


def test_blocking_detours_and_unblocking_restores() -> None:
    graph = RoadGraph.from_layout(LAYOUT)
    before = graph.distance_matrix.copy()
    a, b = LAYOUT.human_edges[0]
    length = graph.distance(a, b)
    graph.block_edge(a, b)
    assert graph.distance(a, b) > length
    assert np.allclose(graph.distance_matrix, reference_matrix(graph))
    assert b not in graph.neighbors(a)
    graph.unblock_edge(b, a)
    assert np.allclose(graph.distance_matrix, before)
    with pytest.raises(KeyError):
        graph.block_edge(SW, NE)


@st.composite
def random_graphs(draw: st.DrawFn) -> tuple[list[tuple[float, float]], list[tuple[int, int]]]:
    """Random points with random edges between nearby ones (often disconnected, up to 80)."""
    n = draw(st.integers(2, 80))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0.0, 10.0, size=(n, 2))
    radius = draw(st.floats(1.0, 4.0))
    gaps = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if gaps[i, j] < radius]
    keep = [p for p in pairs if rng.random() < 0.7] or [(0, 1)]
    return [tuple(p) for p in xy.tolist()], keep


@settings(max_examples=40, deadline=None)
@given(random_graphs(), st.lists(st.integers(0, 10**6), min_size=1, max_size=8))
def test_distance_matrix_equals_a_fresh_computation_after_edge_changes(
    graph_data: tuple[list[tuple[float, float]], list[tuple[int, int]]], picks: list[int]
) -> None:
    xy, edges = graph_data
    graph = RoadGraph(list(range(len(xy))), xy, edges, walkable_margin=0.5)
    assert np.allclose(graph.distance_matrix, reference_matrix(graph))
    for pick in picks:
        a, b = edges[pick % len(edges)]
        if frozenset((a, b)) in {frozenset(p) for p in graph.blocked_edges}:
            graph.unblock_edge(a, b)
        else:
            graph.block_edge(a, b)
        assert np.allclose(graph.distance_matrix, reference_matrix(graph))
        free = [e for e in edges if frozenset(e) not in {frozenset(p) for p in graph.blocked_edges}]
        if free:
            fresh = RoadGraph(list(range(len(xy))), xy, free, walkable_margin=0.5)
            order = [fresh.index[node] for node in graph.ids]
            assert np.allclose(graph.distance_matrix, fresh.distance_matrix[np.ix_(order, order)])
    target = graph.ids[-1]
    if math.isfinite(graph.distance(graph.ids[0], target)):
        assert_road_path(graph, graph.path(graph.ids[0], target), graph.ids[0], target)


def test_graph_rejects_zero_length_edges_and_empty_graphs() -> None:
    with pytest.raises(ValueError, match="zero length"):
        RoadGraph(["a", "b"], [(0.0, 0.0), (0.0, 0.0)], [("a", "b")], walkable_margin=0.5)
    with pytest.raises(ValueError, match="at least one edge"):
        RoadGraph(["a"], [(0.0, 0.0)], [], walkable_margin=0.5)


# --------------------------------------------------------------------------- grids


def test_grid_distances_follow_straight_lines_and_go_round_walls() -> None:
    free = np.ones((20, 20), dtype=bool)
    open_grid = RoadGraph.from_grid(free, 0.5)
    assert isinstance(open_grid, GridGraph)
    targets = np.array([open_grid.index[open_grid.nearest_node(9.25, 7.75)]])
    start = np.array([[0.75, 0.25]])
    straight = float(np.hypot(9.25 - 0.75, 7.75 - 0.25))
    assert open_grid.travel_distances(start, targets)[0, 0] == pytest.approx(straight, rel=0.03)
    walled = free.copy()
    walled[2:, 10] = False  # a wall at x = 5..5.5 m with a gap at the bottom
    graph = RoadGraph.from_grid(walled, 0.5, connectivity=8)
    assert np.allclose(graph.distance_matrix, reference_matrix(graph))
    left, right = graph.nearest_node(2.25, 8.25), graph.nearest_node(8.25, 8.25)
    assert graph.distance(left, right) > 2 * math.hypot(2.75, 7.25)  # via the gap, not 6 m
    assert not graph.walkable(np.array([[5.25, 5.0]]))[0]
    assert graph.walkable(np.array([[5.25, 0.5]]))[0]


# --------------------------------------------------------------------------- deviation


def test_ellipse_contains_its_foci_and_axis_ends_but_not_beyond() -> None:
    detector = DeviationDetector(corridor(), ["c2", "c4"])
    r = detector.switch_radius
    assert detector.inside(2.0, 0.0) and detector.inside(4.0, 0.0)
    assert detector.inside(2.0 - r, 0.0) and detector.inside(4.0 + r - 1e-9, 0.0)
    assert not detector.inside(2.0 - r - 0.01, 0.0)
    assert not detector.inside(4.0 + r + 0.01, 0.0)
    semi_minor = math.sqrt((1.0 + r) ** 2 - 1.0)
    assert detector.inside(3.0, semi_minor - 0.01)
    assert not detector.inside(3.0, semi_minor + 0.01)
    assert not detector.inside(3.0, -1.0)


def test_deviating_after_four_consecutive_cycles_outside() -> None:
    detector = DeviationDetector(corridor(), ["c0", "c1", "c2", "c3"])
    outside, inside = (0.5, 1.0), (0.5, 0.1)
    assert [detector.update(*outside) for _ in range(3)] == [False, False, False]
    assert detector.update(*inside) is False  # back inside: the count restarts
    assert [detector.update(*outside) for _ in range(3)] == [False] * 3
    assert detector.update(*outside) is True
    assert detector.update(*inside) is True  # latched until a new plan is followed


def test_next_node_becomes_current_within_the_switch_radius() -> None:
    detector = DeviationDetector(corridor(), ["c0", "c1", "c2"])
    detector.update(1.0 - 0.26, 0.0)
    assert (detector.current, detector.next) == ("c0", "c1")
    detector.update(1.0 - 0.24, 0.0)
    assert (detector.current, detector.next) == ("c1", "c2")
    detector.update(2.1, 0.0)
    assert detector.finished and detector.current == "c2"


def test_alarm_clears_once_the_new_plan_is_followed() -> None:
    graph = corridor()
    detector = DeviationDetector(graph, ["c0", "c1", "c2"])
    for _ in range(4):
        detector.update(5.0, 1.0)
    assert detector.deviating
    detector.set_path(["b5", "c5", "c6"])
    assert detector.update(3.0, 3.0) is True  # not following yet
    assert detector.update(5.0, 0.8) is False  # inside the new plan's area
    for _ in range(4):
        detector.update(9.0, 3.0)
    assert detector.deviating
    detector.set_path(["c8"])  # stop at c8: already finished, clears on arrival
    assert detector.update(9.0, 0.5) is True
    assert detector.update(8.1, 0.1) is False
    with pytest.raises(KeyError):
        detector.set_path(["c0", "nowhere"])


# --------------------------------------------------------------------------- observation


@settings(max_examples=100, deadline=None)
@given(
    st.integers(1, 5),
    st.integers(0, 16),
    st.integers(0, 2**31 - 1),
)
def test_observation_is_within_zero_and_one(goals: int, alternatives: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    d = rng.uniform(0, 20, goals)
    alts = rng.uniform(0, 20, (alternatives, goals))
    alts[rng.random(alts.shape) < 0.2] = np.inf
    d[rng.random(goals) < 0.1] = np.inf
    o = observation_vector(d, alts)
    assert o.shape == (goals,) and np.all((o >= 0.0) & (o <= 1.0))


def test_observation_degenerate_cases_are_neutral() -> None:
    alts = np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 5.0], [2.0, 2.0, np.inf]])
    o = observation_vector(np.array([1.0, 2.0, np.inf]), alts)
    assert o[0] == 1.0  # as good as the best alternative
    assert o[1] == 0.5  # max D = min D
    assert o[2] == 0.5  # unreachable from the new position
    assert observation_vector(np.array([2.5]), np.array([[1.0], [np.inf]]))[0] == 0.5
    assert observation_vector(np.array([9.0]), np.array([[1.0], [3.0]]))[0] == 0.0  # clipped


# --------------------------------------------------------------------------- HMM


@pytest.mark.parametrize("states", [1, 2, 5, 8])
def test_transition_rows_sum_to_one(states: int) -> None:
    hmm = GoalFilter(states)
    assert np.allclose(hmm.transition.sum(axis=1), 1.0)
    if states > 1:
        assert np.allclose(np.diag(hmm.transition), ALPHA)
        assert hmm.transition[0, 1] == pytest.approx((1 - ALPHA) / (states - 1))
    assert np.allclose(hmm.belief, 1.0 / states)


def test_states_are_the_goals_plus_the_original_goal_merged_if_duplicate(
    warehouse: RoadGraph,
) -> None:
    centre = warehouse.nearest_node(MIDDLE, (SOUTH + NORTH) / 2)
    separate = IntentionEstimator(warehouse, LAYOUT.human_goals, original_goal=centre)
    assert separate.states == (SW, SE, NW, NE, centre)
    assert separate.filter.transition[0, 1] == pytest.approx((1 - ALPHA) / 4)
    merged = IntentionEstimator(warehouse, LAYOUT.human_goals, original_goal=SE)
    assert merged.states == (SW, SE, NW, NE)
    assert merged.filter.transition[0, 1] == pytest.approx((1 - ALPHA) / 3)


def test_small_moves_make_no_update(warehouse: RoadGraph) -> None:
    estimator = IntentionEstimator(warehouse, LAYOUT.human_goals)
    assert estimator.update(12.0, SOUTH) is False  # the first position only anchors
    assert estimator.update(12.1, SOUTH) is False  # under min_step
    assert estimator.update(12.3, SOUTH) is True
    assert estimator.observe(20.0, NORTH + 40.0) is None  # no walkable alternative off the map


@pytest.mark.parametrize("method", ["forward", "viterbi"])
def test_walking_straight_to_a_goal_makes_it_the_most_probable(
    warehouse: RoadGraph, method: str
) -> None:
    estimator = IntentionEstimator(warehouse, LAYOUT.human_goals, method=method)
    start, ahead = warehouse.nearest_node(MIDDLE - 4, SOUTH), warehouse.nearest_node(MIDDLE, SOUTH)
    for x, y in walk(warehouse, warehouse.path(start, ahead)):  # 4 m east along the south side
        estimator.update(float(x), float(y))
    probabilities = estimator.probabilities()
    assert max(probabilities, key=probabilities.get) == SE
    assert sum(probabilities.values()) == pytest.approx(1.0)


@pytest.mark.parametrize(("method", "emission"), [("forward", "exp"), ("viterbi", "tanh")])
def test_turning_towards_another_goal_makes_it_win(
    warehouse: RoadGraph, method: str, emission: str
) -> None:
    estimator = IntentionEstimator(warehouse, LAYOUT.human_goals, method=method, emission=emission)
    start, corner = warehouse.nearest_node(MIDDLE - 4, SOUTH), warehouse.nearest_node(MIDDLE, SOUTH)
    for x, y in walk(warehouse, warehouse.path(start, corner)):
        estimator.update(float(x), float(y))
    first = estimator.probabilities()
    assert max(first, key=first.get) == SE
    top, west = warehouse.nearest_node(MIDDLE, NORTH), warehouse.nearest_node(MIDDLE - 4, NORTH)
    turn = warehouse.path(corner, top) + warehouse.path(top, west)[1:]
    for x, y in walk(warehouse, turn):
        estimator.update(float(x), float(y))
    final = estimator.probabilities()
    assert max(final, key=final.get) == NW


# --------------------------------------------------------------------------- decision rule


def test_decision_keeps_the_original_goal_when_it_is_close_to_the_best(
    warehouse: RoadGraph,
) -> None:
    original = warehouse.nearest_node(MIDDLE, (SOUTH + NORTH) / 2)
    start = warehouse.nearest_node(MIDDLE - 4, SOUTH)
    probabilities = {SW: 0.30, SE: 0.15, NW: 0.15, NE: 0.14, original: 0.26}  # gap 0.04 < 0.0625
    assert original_goal_likely(probabilities, original)
    likely, paths = decide(probabilities, original, warehouse, start)
    assert likely and [p.goal for p in paths] == [original]
    assert paths[0].probability == 0.26
    assert_road_path(warehouse, paths[0].nodes, start, original)


def test_decision_reports_every_goal_above_the_threshold(warehouse: RoadGraph) -> None:
    original = warehouse.nearest_node(MIDDLE, (SOUTH + NORTH) / 2)
    start = warehouse.nearest_node(MIDDLE - 4, SOUTH)
    probabilities = {SW: 0.10, SE: 0.45, NW: 0.05, NE: 0.30, original: 0.10}  # 0.8/g = 0.2
    assert not original_goal_likely(probabilities, original)
    likely, paths = decide(probabilities, original, warehouse, start)
    assert not likely
    assert [p.goal for p in paths] == [SE, NE]
    for path in paths:
        assert_road_path(warehouse, path.nodes, start, path.goal)
    # no goal above 0.8/g (g = 3: 0.267): the most probable one is reported
    uniform = dict.fromkeys(LAYOUT.human_goals, 0.25)
    likely, paths = decide(uniform, None, warehouse, start)
    assert not likely and [p.goal for p in paths] == [SW]


def test_recognizer_reports_paths_to_where_the_worker_goes(warehouse: RoadGraph) -> None:
    start = warehouse.nearest_node(MIDDLE - 4, SOUTH)
    recognizer = HumanIntentionRecognizer(warehouse, LAYOUT.human_goals, warehouse.path(start, SW))
    route = warehouse.path(start, NE)  # told to walk to the south-west corner, walks north-east
    points = walk(warehouse, route)[:-7]  # stop 2 m short of the goal
    predictions = [recognizer.update(float(x), float(y)) for x, y in points]
    assert not predictions[0].deviating and predictions[0].paths == []
    final = predictions[-1]
    assert final.deviating and not final.original_goal_likely
    assert final.paths[0].goal == NE
    here = warehouse.nearest_node(*points[-1])
    for path in final.paths:
        assert_road_path(warehouse, path.nodes, here, path.goal)
    recognizer.set_path(warehouse.path(here, NE))
    assert recognizer.update(*points[-1]).deviating is False  # follows the new plan


# --------------------------------------------------------------------------- SHIR


def test_shir_follows_a_straight_corridor() -> None:
    graph = corridor(length=16)
    shir = SimpleHIR(graph, ["c5", "b5"], lookahead_m=8.0)  # planned: up the side branch
    predictions = [shir.update(x, 0.02) for x in np.arange(1.0, 3.01, 0.25)]
    last = predictions[-1]
    assert last.deviating and not last.original_goal_likely
    nodes = last.paths[0].nodes
    assert nodes == tuple(f"c{i}" for i in range(3, 12))  # straight on past the b5 branch
    assert last.probabilities == {"c11": 1.0}
    assert shir.predict_path(3.0, 0.0, None) == ["c3"]  # no motion, no heading


def test_large_graphs_find_nearest_edges_through_the_midpoint_tree() -> None:
    side = 30
    ids = [(i, j) for i in range(side) for j in range(side)]
    xy = [(float(i), float(j)) for i, j in ids]
    edges = [((i, j), (i + 1, j)) for i in range(side - 1) for j in range(side)]
    edges += [((i, j), (i, j + 1)) for i in range(side) for j in range(side - 1)]
    graph = RoadGraph(ids, xy, edges, walkable_margin=0.5)
    assert len(graph.lengths) > 1024  # the KD-tree path
    points = np.random.default_rng(3).uniform(-2.0, side + 1.0, size=(200, 2))
    _, gaps = graph.nearest_edges(points)
    a, b = graph.xy[graph.edges[:, 0]], graph.xy[graph.edges[:, 1]]
    t = np.clip(np.einsum("kej,ej->ke", points[:, None] - a, b - a), 0.0, 1.0)  # unit edges
    closest = a + t[..., None] * (b - a)
    brute = np.hypot(*(points[:, None] - closest).transpose(2, 0, 1)).min(axis=1)
    assert np.allclose(gaps, brute)


# --------------------------------------------------------------------------- large graphs


def test_a_large_graph_computes_rows_on_demand_and_agrees_with_the_dense_one(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    dense = RoadGraph.from_layout(LAYOUT)
    monkeypatch.setattr("services.hir.estimator.DENSE_MAX_NODES", 100)
    monkeypatch.setattr("services.hir.estimator.LAZY_ROWS_KEPT", 8)
    lazy = RoadGraph.from_layout(LAYOUT)
    assert lazy.large and not dense.large
    goals = list(LAYOUT.human_goals)
    points = walk(dense, dense.path(SW, NE))
    edges = [LAYOUT.human_edges[k] for k in (0, 40, 80, 120, 160)]
    for step in range(len(edges) * 2):
        a, b = edges[step % len(edges)]
        for graph in (dense, lazy):
            (graph.unblock_edge if step >= len(edges) else graph.block_edge)(a, b)
        for x, y in [(SW, NE), (NW, SE), (SE, NE), (a, b), (goals[0], a)]:
            assert lazy.distance(x, y) == pytest.approx(dense.distance(x, y))
        assert_road_path(lazy, lazy.path(SW, NE), SW, NE)  # ties may break differently
        walk_d = dense.walkable_and_distances(points, np.array([dense.index[g] for g in goals]))
        walk_l = lazy.walkable_and_distances(points, np.array([lazy.index[g] for g in goals]))
        assert np.array_equal(walk_d[0], walk_l[0])
        assert np.allclose(walk_d[1], walk_l[1])
        assert len(lazy._kept_rows) <= 8, "kept rows are not bounded"
    order = [lazy.index[n] for n in dense.ids]
    assert np.allclose(lazy.distance_matrix[np.ix_(order, order)], dense.distance_matrix)


def _large_default_graph() -> RoadGraph:
    """The default layout's walkway built as a large graph (rows of F on demand)."""
    import services.hir.estimator as estimator

    saved = estimator.DENSE_MAX_NODES
    estimator.DENSE_MAX_NODES = 100
    try:
        return RoadGraph.from_layout(LAYOUT)
    finally:
        estimator.DENSE_MAX_NODES = saved


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.integers(0, 10**6)), min_size=1, max_size=12))
def test_a_large_graph_keeps_exactly_the_rows_a_change_of_weights_leaves_exact(ops) -> None:
    """After every block or unblock, a kept row is dropped if and only if the change alters
    it (a fresh Dijkstra over the new weights differs), and every row kept is exact."""
    lazy = _large_default_graph()
    goals = np.array([lazy.index[g] for g in LAYOUT.human_goals])
    edges = list(LAYOUT.human_edges)
    for block, pick in ops:
        lazy._columns(goals)  # the goal rows, kept
        before = {source: row.copy() for source, row in lazy._kept_rows.items()}
        a, b = edges[pick % len(edges)]
        (lazy.block_edge if block else lazy.unblock_edge)(a, b)
        sources = np.array(sorted(before), dtype=np.intp)
        for source, fresh in zip(sources, lazy._dijkstra(sources), strict=True):
            unchanged = np.array_equal(before[int(source)], fresh)
            assert (int(source) in lazy._kept_rows) == unchanged, (block, a, b, source)
            if unchanged:
                assert np.array_equal(lazy._kept_rows[int(source)], fresh)


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.integers(0, 10**6), max_size=6),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 10**6)), min_size=1, max_size=6),
)
def test_a_large_graph_walks_shortest_paths_down_the_goal_rows(blocked, pairs) -> None:
    """With edges blocked: every path the large graph reads off a goal's row is a shortest
    path over free edges, and its distances, read off either row, are the dense graph's."""
    dense, lazy = RoadGraph.from_layout(LAYOUT), _large_default_graph()
    edges, nodes = list(LAYOUT.human_edges), list(LAYOUT.human_nodes)
    for pick in blocked:
        for graph in (dense, lazy):
            graph.block_edge(*edges[pick % len(edges)])
    lazy._columns(np.array([lazy.index[g] for g in LAYOUT.human_goals]))  # goal rows kept
    for a_pick, b_pick in pairs:
        a = nodes[a_pick % len(nodes)]
        for b in (nodes[b_pick % len(nodes)], *LAYOUT.human_goals):
            expected = dense.distance(a, b)
            assert lazy.distance(a, b) == pytest.approx(expected)
            if np.isfinite(expected):
                assert_road_path(lazy, lazy.path(a, b), a, b)
            else:
                with pytest.raises(ValueError):
                    lazy.path(a, b)
