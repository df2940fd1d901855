"""FastMotionModel: the planner's goal-distance tables, from scipy, in a bounded cache."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common.layout import load_layout
from services.common.resources import ResourceGraph
from services.fleet.distances import FastMotionModel
from services.fleet.planner import MotionModel

LAYOUT = load_layout("default")
GRAPH = ResourceGraph.from_layout(LAYOUT)


def test_tables_equal_the_planners_own() -> None:
    reference, fast = MotionModel(GRAPH), FastMotionModel(GRAPH, kept=4)
    goals = [*sorted(LAYOUT.chargers)[:3], *sorted(LAYOUT.stations)[:2]]
    goals = [LAYOUT.stations[g].node if g in LAYOUT.stations else g for g in goals]
    goals += [rack.node for rack in list(LAYOUT.racks.values())[:5]]
    for goal in goals:
        expected, got = reference.distances(goal), fast.distances(goal)
        assert got.keys() == expected.keys(), goal
        assert all(got[n] == pytest.approx(expected[n], abs=1e-9) for n in expected), goal


def test_the_cache_is_bounded_and_least_recently_used() -> None:
    fast = FastMotionModel(GRAPH, kept=2)
    a, b, c = sorted(LAYOUT.chargers)[:3]
    table_a = fast.distances(a)
    fast.distances(b)
    assert fast.distances(a) is table_a, "a cached table was computed again"
    fast.distances(c)  # evicts b, the least recently used
    assert fast.computed == 3
    assert fast.distances(a) is table_a
    fast.distances(b)
    assert fast.computed == 4, "b should have been evicted and computed again"
    assert len(fast._tables) == 2


def test_a_table_reads_like_the_dict_it_replaces() -> None:
    reference, fast = MotionModel(GRAPH), FastMotionModel(GRAPH)
    goal = next(iter(LAYOUT.racks.values())).node
    expected, got = reference.distances(goal), fast.distances(goal)
    unreachable = next((n for n in fast.neighbors if n not in expected), None)
    assert len(got) == len(expected)
    assert sorted(got) == sorted(expected), "the keys are the nodes that reach the goal"
    assert got[goal] == 0.0 and got.get(goal) == 0.0
    assert got.get("no such node") is None and got.get("no such node", -1.0) == -1.0
    assert "no such node" not in got and 42 not in got
    with pytest.raises(KeyError):
        got["no such node"]
    if unreachable is not None:  # a node that cannot reach the goal is not a key
        assert unreachable not in got and got.get(unreachable, -1.0) == -1.0
    assert dict(got.items()) == pytest.approx(expected)


def test_a_table_is_an_array_not_a_dict() -> None:
    fast = FastMotionModel(GRAPH)
    table = fast.distances(sorted(LAYOUT.chargers)[0])
    assert table.nbytes == 8 * len(fast.neighbors), "one float per node of the graph"


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(sorted(LAYOUT.chargers)),
    st.sets(st.sampled_from(sorted(LAYOUT.nodes)), max_size=40),
    st.integers(0, 30),
)
def test_the_nearest_nodes_are_those_a_full_sort_puts_first(goal, excluded, count) -> None:
    """Ties in distance are many on a grid: they go by node id, as in the sort."""
    table = FastMotionModel(GRAPH, kept=1).distances(goal)
    by_sort = sorted(
        (n for n in LAYOUT.nodes if n not in excluded and n in table),
        key=lambda n: (table.get(n), n),
    )
    found = table.nearest(count, excluded)
    if len(by_sort) < count:
        assert found is None
    else:
        assert found == by_sort[:count]
