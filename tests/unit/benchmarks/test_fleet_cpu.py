"""The fleet_cpu benchmark's count of the large sets a process holds."""

from __future__ import annotations

from benchmarks.fleet_cpu import large_sets


def test_large_sets_counts_the_frozensets_held_over_the_bound_and_forgets_dropped_ones():
    before = large_sets(members=5_000)
    held = [frozenset(f"n{i}_{k}" for i in range(6_000)) for k in range(3)]
    during = large_sets(members=5_000)
    assert during["count"] == before["count"] + 3
    assert during["mb"] >= before["mb"] + 3 * 0.1
    del held
    assert large_sets(members=5_000)["count"] == before["count"]
