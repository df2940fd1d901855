"""The resource graph's conflict sets: pinned semantics and an O(n²) reference."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common.layout import Lane, Layout, Node, NodeKind, RobotLimits
from services.common.resources import ResourceGraph, lane_id

FOOTPRINT = 0.7  # two radii of the default robot (0.35 m)


def make_layout(
    points: dict[str, tuple[float, float]], lanes: list[tuple[str, str]], radius: float = 0.35
) -> Layout:
    """A bare (unvalidated) layout: just nodes and lanes, which is all a ResourceGraph reads."""
    return Layout(
        name="t",
        nodes={n: Node(n, float(x), float(y), NodeKind.ROAD) for n, (x, y) in points.items()},
        lanes=tuple(Lane(a, b) for a, b in lanes),
        racks={},
        stations={},
        chargers=(),
        entries=(),
        human_nodes=(),
        human_edges=(),
        human_goals=(),
        robot=RobotLimits(radius=radius),
    )


def grid(width: int, height: int, diagonals: tuple[tuple[str, str], ...] = ()) -> Layout:
    """A 1 m grid of nodes ``x_y`` with 4-neighbour lanes, plus the given extra lanes."""
    points = {f"{x}_{y}": (x, y) for x in range(width) for y in range(height)}
    lanes = [(f"{x}_{y}", f"{x + 1}_{y}") for x in range(width - 1) for y in range(height)]
    lanes += [(f"{x}_{y}", f"{x}_{y + 1}") for x in range(width) for y in range(height - 1)]
    return make_layout(points, lanes + list(diagonals))


# --------------------------------------------------------------------------- the reference


def reference_segment_distance(p: np.ndarray, q: np.ndarray, r: np.ndarray, s: np.ndarray) -> float:
    """Minimum distance between segments pq and rs (points when p == q), one pair at a time."""

    def point_segment(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        ab = b - a
        denom = float(ab @ ab)
        t = 0.0 if denom == 0.0 else min(1.0, max(0.0, float((x - a) @ ab) / denom))
        return float(np.hypot(*(a + t * ab - x)))

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    if not (np.array_equal(p, q) or np.array_equal(r, s)):
        d1, d2 = cross(r, s, p), cross(r, s, q)
        d3, d4 = cross(p, q, r), cross(p, q, s)
        if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 * d2 < 0 and d3 * d4 < 0:
            return 0.0  # proper crossing
    return min(
        point_segment(p, r, s),
        point_segment(q, r, s),
        point_segment(r, p, q),
        point_segment(s, p, q),
    )


def reference_conflicts(graph: ResourceGraph) -> dict[str, frozenset[str]]:
    """Every pair of resources whose shapes come closer than the footprint (all pairs tried)."""
    found: dict[str, set[str]] = {rid: set() for rid in graph.lengths}
    for a, b in itertools.combinations(graph.lengths, 2):
        if reference_segment_distance(*graph.shape(a), *graph.shape(b)) < graph.footprint - 1e-9:
            found[a].add(b)
            found[b].add(a)
    return {rid: frozenset(others) for rid, others in found.items()}


# --------------------------------------------------------------------------- pinned semantics


def test_grid_conflicts_are_the_topological_ones():
    layout = grid(4, 3)
    graph = ResourceGraph.from_layout(layout)
    assert graph.footprint == FOOTPRINT
    assert list(graph.conflicts) == list(graph.lengths)  # every resource, in resource order
    for node in layout.nodes:
        # A node conflicts exactly with the lanes into it; never with another node 1 m away.
        assert graph.conflicts[node] == frozenset(graph.lanes_at[node])
    for lane, (a, b) in graph.ends.items():
        sharing = {*graph.lanes_at[a], *graph.lanes_at[b]} - {lane}
        assert graph.conflicts[lane] == frozenset({a, b} | sharing)


def test_conflicts_are_symmetric_and_never_reflexive():
    graph = ResourceGraph.from_layout(grid(3, 3))
    for rid, others in graph.conflicts.items():
        assert rid not in others
        assert all(rid in graph.conflicts[o] for o in others)
    assert graph.in_conflict("0_0", "0_0")
    assert graph.in_conflict("0_0", lane_id("0_0", "1_0"))
    assert not graph.in_conflict("0_0", "1_1")


def test_far_things_do_not_conflict():
    graph = ResourceGraph.from_layout(grid(4, 4))
    # Parallel lanes 1 m apart, a node and a lane 1 m away, nodes on the diagonal.
    assert not graph.in_conflict(lane_id("0_0", "1_0"), lane_id("0_1", "1_1"))
    assert not graph.in_conflict("0_1", lane_id("1_0", "1_1"))
    assert not graph.in_conflict(lane_id("0_0", "1_0"), lane_id("2_0", "3_0"))
    assert not graph.in_conflict("0_0", "3_3")


def test_crossing_diagonal_lanes_conflict():
    diagonals = (("0_0", "1_1"), ("1_0", "0_1"))
    graph = ResourceGraph.from_layout(grid(3, 3, diagonals))
    d1, d2 = lane_id("0_0", "1_1"), lane_id("1_0", "0_1")
    # Every end of one diagonal is 1/sqrt(2) m > 0.7 m from the other: only the crossing counts.
    assert graph.in_conflict(d1, d2)
    assert not graph.in_conflict(d1, "1_0")
    assert not graph.in_conflict(d1, lane_id("1_0", "2_0"))
    assert graph.in_conflict(d1, lane_id("0_1", "1_1"))  # they share node 1_1


def test_long_crossing_lanes_conflict_although_their_ends_are_far():
    points = {"w": (0.0, 5.0), "e": (10.0, 5.0), "s": (5.0, 0.0), "n": (5.0, 10.0)}
    graph = ResourceGraph.from_layout(make_layout(points, [("w", "e"), ("s", "n")]))
    assert graph.in_conflict(lane_id("w", "e"), lane_id("n", "s"))
    assert graph.conflicts["w"] == frozenset({lane_id("w", "e")})


def test_nodes_closer_than_the_footprint_conflict():
    points = {"a": (0.0, 0.0), "b": (0.6, 0.0), "c": (1.3, 0.0), "d": (0.3, 0.6), "e": (0.3, 0.65)}
    graph = ResourceGraph.from_layout(make_layout(points, [("b", "c")]))
    assert graph.in_conflict("a", "b")  # 0.6 m
    assert graph.in_conflict("a", "d")  # 0.671 m
    assert not graph.in_conflict("a", "e")  # 0.716 m
    assert not graph.in_conflict("a", "c")  # 1.3 m
    assert not graph.in_conflict("d", "c")  # 1.166 m, but d is 0.671 m from the lane b-c:
    assert graph.in_conflict("d", lane_id("b", "c"))


def test_footprint_boundary_is_exclusive():
    points = {"a": (0.0, 0.0), "b": (0.7, 0.0), "c": (0.0, 0.699)}
    graph = ResourceGraph.from_layout(make_layout(points, []))
    assert not graph.in_conflict("a", "b")  # exactly the footprint apart: cannot touch
    assert graph.in_conflict("a", "c")


def test_footprint_can_be_given():
    graph = ResourceGraph.from_layout(grid(3, 1), footprint=2.5)
    assert graph.in_conflict("0_0", "2_0")
    assert graph.conflicts == reference_conflicts(graph)


def test_matches_the_reference_on_a_grid_with_diagonals():
    diagonals = (("0_0", "1_1"), ("1_0", "0_1"), ("2_2", "4_3"), ("0_3", "4_0"))
    graph = ResourceGraph.from_layout(grid(5, 4, diagonals))
    assert graph.conflicts == reference_conflicts(graph)


# --------------------------------------------------------------------------- random layouts

coordinate = st.one_of(
    st.integers(0, 8).map(float),  # grid points: exact distances of 0.7 and 1 m occur
    st.integers(0, 80).map(lambda i: i / 10),
    st.floats(0.0, 8.0, allow_nan=False),
)


@st.composite
def random_layouts(draw: st.DrawFn) -> tuple[Layout, float | None]:
    """Up to 14 nodes on an 8 m square (some coinciding), random lanes, random footprints."""
    xy = draw(st.lists(st.tuples(coordinate, coordinate), min_size=1, max_size=14))
    points = {f"n{i}": p for i, p in enumerate(xy)}
    pairs = list(itertools.combinations(points, 2))
    lanes = draw(st.lists(st.sampled_from(pairs), unique=True, max_size=20)) if pairs else []
    radius = draw(st.sampled_from([0.35, 0.5, 0.05]))
    footprint = draw(st.one_of(st.none(), st.floats(0.0, 3.0), st.sampled_from([0.7, 1.0])))
    return make_layout(points, lanes, radius), footprint


@settings(max_examples=300, deadline=None)
@given(random_layouts())
def test_matches_the_reference_on_random_layouts(case: tuple[Layout, float | None]):
    layout, footprint = case
    graph = ResourceGraph.from_layout(layout, footprint)
    assert graph.conflicts == reference_conflicts(graph)


def test_matches_the_reference_on_a_jittered_grid():
    rng = np.random.default_rng(3)
    layout = grid(7, 6)
    jittered = {
        n: (node.x + float(rng.normal(0, 0.2)), node.y + float(rng.normal(0, 0.2)))
        for n, node in layout.nodes.items()
    }
    extra = [("0_0", "6_5"), ("6_0", "0_5"), ("3_0", "3_5")]
    lanes = [(lane.a, lane.b) for lane in layout.lanes] + extra
    graph = ResourceGraph.from_layout(make_layout(jittered, lanes))
    assert graph.conflicts == reference_conflicts(graph)
