"""Owner-tagged timelines: intervals, margins, windows, removal by owner."""

from unittest.mock import patch

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.fleet.timeline import (
    FOREVER,
    Interval,
    Kind,
    ResourceTimelines,
    Timeline,
    Windows,
    usable_windows,
)

CONFLICTS = {"a": {"a|b"}, "b": {"a|b", "b|c"}, "c": {"b|c"}, "a|b": {"a", "b", "b|c"}}
CONFLICTS["b|c"] = {"b", "c", "a|b"}


def test_timeline_keeps_intervals_sorted_and_finds_overlaps():
    line = Timeline()
    for iv in (Interval(50, 60, "x"), Interval(0, 100, "y"), Interval(10, 20, "z")):
        line.add(iv)
    assert [iv.owner for iv in line] == ["y", "z", "x"]
    assert [iv.owner for iv in line.overlapping(55, 56)] == ["y", "x"]
    assert [iv.owner for iv in line.overlapping(20, 50)] == ["y"]  # half-open: no z, no x
    assert list(line.overlapping(100, 200)) == []
    line.remove(Interval(0, 100, "y"))
    assert [iv.owner for iv in line.overlapping(55, 56)] == ["x"]
    with pytest.raises(KeyError):
        line.remove(Interval(0, 100, "y"))


def test_meeting_intervals_leave_no_window_and_the_margin_shortens_gaps():
    # [0, 1000) and [1000, 2000) meet: nothing fits between them.
    w = usable_windows([(0, 1000), (1000, 2000)], margin_ms=200)
    assert list(zip(w.starts, w.lasts, strict=True)) == [(-FOREVER, -200), (2000, FOREVER)]
    # A 150 ms gap cannot hold even a zero-length step plus a 200 ms margin.
    w = usable_windows([(0, 1000), (1150, 2000)], margin_ms=200)
    assert (1000, 950) not in zip(w.starts, w.lasts, strict=True)
    assert len(w.starts) == 2
    # A 500 ms gap holds steps leaving by 1300.
    w = usable_windows([(0, 1000), (1500, 2000)], margin_ms=200)
    assert (1000, 1300) in zip(w.starts, w.lasts, strict=True)


def test_reserving_writes_physical_and_conflicting_with_the_margin():
    store = ResourceTimelines(CONFLICTS, margin_ms=200)
    store.reserve("r1", "a|b", 1000, 2000)
    assert store.timeline("a|b", Kind.PHYSICAL) == [Interval(1000, 2200, "r1")]
    for other in ("a", "b", "b|c"):
        assert store.timeline(other, Kind.CONFLICTING) == [Interval(1000, 2200, "r1")]
    assert store.timeline("c", Kind.CONFLICTING) == []
    # A step leaving node b at 2000 overlaps the margin; one entering at 2200 does not.
    assert not store.is_free("b", 2100, 2150)
    assert store.is_free("b", 2200, 3000)
    assert store.is_free("b", 500, 800)  # 800 + 200 == 1000: meets, no overlap
    assert not store.is_free("b", 500, 801)
    assert store.is_free("b", 0, 5000, ignore={"r1"})


def test_remove_owner_removes_every_interval_of_every_kind():
    store = ResourceTimelines(CONFLICTS, margin_ms=100)
    store.reserve("r1", "a", 0, 100)
    store.reserve("r1", "a|b", 100, 900)
    store.reserve("r2", "c", 0, 5000)
    store.block("human:h1", "b", 0, 10_000)
    store.slow("human:h1", "b|c", 0, 10_000)
    assert store.owners() == {"r1", "r2", "human:h1"}
    assert store.remove_owner("r1") == 2 + 1 + 3
    assert store.owners() == {"r2", "human:h1"}
    assert all(iv.owner != "r1" for r in CONFLICTS for k in Kind for iv in store.timeline(r, k))
    assert store.remove_owner("human:h1") == 2
    assert not store.has("b", Kind.BLOCK) and not store.has("b|c", Kind.SLOW)
    assert store.remove_owner("nobody") == 0


def test_windows_ignore_owners_take_extras_and_slow_zones():
    store = ResourceTimelines(CONFLICTS, margin_ms=0)
    store.reserve("r1", "b", 1000, 2000)
    store.slow("human:h1", "b", 3000, 4000)
    pairs = lambda w: list(zip(w.starts, w.lasts, strict=True))  # noqa: E731
    assert pairs(store.windows("b")) == [(-FOREVER, 1000), (2000, FOREVER)]
    assert pairs(store.windows("b", include_slow=True)) == [
        (-FOREVER, 1000),
        (2000, 3000),
        (4000, FOREVER),
    ]
    assert pairs(store.windows("b", ignore={"r1"})) == [(-FOREVER, FOREVER)]
    assert pairs(store.windows("b", extra=[(5000, 6000)])) == [
        (-FOREVER, 1000),
        (2000, 5000),
        (6000, FOREVER),
    ]
    assert pairs(store.windows("b", include_slow=True, min_duration_ms=1500)) == [
        (-FOREVER, 1000),
        (4000, FOREVER),
    ]
    store.remove_owner("r1")
    assert pairs(store.windows("b")) == [(-FOREVER, FOREVER)]  # the cache was invalidated


def test_prune_forgets_the_past_only():
    store = ResourceTimelines(CONFLICTS, margin_ms=0)
    store.reserve("r1", "a", 0, 1000)
    store.reserve("r1", "a", 5000, 6000)
    store.block("h", "c", 0, 500)
    assert store.prune(2000) == 2 + 1  # r1's first step (physical, conflicting), h's block
    assert {e.interval for e in store.entries("r1")} == {Interval(5000, 6000, "r1")}
    assert len(store.entries("r1")) == 2 and store.entries("h") == []


def test_sizes_count_what_is_held_and_what_a_cut_prune_left():
    store = ResourceTimelines(CONFLICTS, margin_ms=0)
    assert set(store.sizes().values()) == {0}
    store.reserve("r1", "b", 0, 1000)  # b, and its two conflicting lanes
    store.block("h", "c", 0, 5000)
    assert store.sizes() == {
        "timelines": 4,
        "owners": 2,
        "intervals": 4,
        "writes_pending": 3,
        "prune_due": 0,
    }
    store.remove_owner("r1")  # its writes wait in the heap until they end
    assert store.sizes()["intervals"] == 1 and store.sizes()["writes_pending"] == 3
    with patch("services.fleet.timeline.time.perf_counter", return_value=10.0):
        store.prune(2000, deadline=5.0)  # past its deadline at once: nothing taken
    assert store.sizes()["writes_pending"] == 3
    store.prune(2000)
    assert store.sizes() == {
        "timelines": 1,
        "owners": 1,
        "intervals": 1,
        "writes_pending": 1,
        "prune_due": 0,
    }


def test_unreserve_removes_one_step_and_nothing_else():
    store = ResourceTimelines(CONFLICTS, margin_ms=100)
    store.reserve("r1", "b", 0, 1000)
    store.reserve("r1", "b", 2000, 3000)
    store.unreserve("r1", "b", 0, 1000)
    assert sorted((e.resource, e.kind, e.interval.start) for e in store.entries("r1")) == sorted(
        [("b", Kind.PHYSICAL, 2000), *((c, Kind.CONFLICTING, 2000) for c in CONFLICTS["b"])]
    )
    assert store.is_free("a|b", 0, 1000) and not store.is_free("a|b", 2000, 2500)
    with pytest.raises(KeyError):
        store.unreserve("r1", "b", 0, 1000)  # gone already
    assert len(store.entries("r1")) == 1 + len(CONFLICTS["b"])


def test_a_long_run_keeps_only_the_timelines_in_use():
    """Robots reserving, releasing and being pruned over an hour: the store holds timelines
    (and expiry entries) for what is reserved now, not for every resource ever used."""
    resources = sorted(CONFLICTS)
    store = ResourceTimelines(CONFLICTS, margin_ms=100)
    for minute in range(60):
        t = minute * 60_000
        for i, owner in enumerate(("r1", "r2", "r3")):
            if (minute + i) % 2:
                store.remove_owner(owner)  # replanned: its old intervals go at once
            resource = resources[(minute + i) % len(resources)]
            store.reserve(owner, resource, t + i * 1000, t + i * 1000 + 500)
        store.block("human:h1", resources[minute % len(resources)], t, t + 2000)
        store.prune(t - 10_000)
    live = {(e.resource, e.kind) for o in store.owners() for e in store.entries(o)}
    assert set(store._lines) == live, "emptied timelines are dropped"
    assert set(store._busy) == {r for r, kind in live if kind is not Kind.SLOW}
    assert len(store._expiry) <= 4 * 2 * 3, "ended writes leave the expiry heap"
    ends = [e.interval.end for o in store.owners() for e in store.entries(o)]
    assert ends and min(ends) > 59 * 60_000 - 10_000


def operations(kinds: list[str], owners: list[str], max_size: int) -> st.SearchStrategy:
    """Lists of (kind, owner, resource, start, length) table operations."""
    return st.lists(
        st.tuples(
            st.sampled_from(kinds),
            st.sampled_from(owners),
            st.sampled_from(sorted(CONFLICTS)),
            st.integers(0, 50),
            st.integers(0, 20),
        ),
        max_size=max_size,
    )


OPS = operations(["reserve", "block", "remove"], ["r1", "r2", "r3"], 30)


@settings(max_examples=100, deadline=None)
@given(OPS, st.sampled_from([0, 50, 100]))
def test_windows_match_a_naive_model(ops, margin):
    """After any sequence of reservations, blocks and removals, the windows and is_free agree
    with a naive list of busy spans."""
    store = ResourceTimelines(CONFLICTS, margin_ms=margin)
    busy: list[tuple[str, str, int, int]] = []  # (owner, resource, start, end) incl. margin
    for op, owner, resource, start10, length10 in ops:
        start, end = start10 * 100, (start10 + length10) * 100
        if op == "reserve":
            store.reserve(owner, resource, start, end)
            busy.append((owner, resource, start, end + margin))
            busy += [(owner, other, start, end + margin) for other in CONFLICTS[resource]]
        elif op == "block":
            store.block(owner, resource, start, end)
            busy.append((owner, resource, start, end))
        else:
            store.remove_owner(owner)
            busy = [b for b in busy if b[0] != owner]
    for resource in CONFLICTS:
        spans = sorted((s, e) for _, r, s, e in busy if r == resource)
        w = store.windows(resource)
        for t in range(-100, 7200, 50):
            for length in (0, 120):
                naive = all(not (t < e and s < t + length + margin) for s, e in spans)
                assert store.is_free(resource, t, t + length) == naive
                fits = any(
                    a <= t and t + length <= b for a, b in zip(w.starts, w.lasts, strict=True)
                )
                assert fits == naive, (resource, t, length)


CHANGES = operations(["reserve", "block", "slow", "remove", "prune", "read"], ["r1", "r2", "h"], 40)


@settings(max_examples=100, deadline=None)
@given(CHANGES, st.sampled_from([0, 100]))
def test_cached_windows_follow_every_change(ops, margin):
    """Windows read between changes (so cached) always equal the gaps of a naive list of the
    intervals still held, with and without slow zones and ignored owners; ``entries`` and
    ``prune`` keep the owner index in step."""
    store = ResourceTimelines(CONFLICTS, margin_ms=margin)
    held: list[tuple[str, str, Kind, int, int]] = []  # (owner, resource, kind, start, end)
    for op, owner, resource, start10, length10 in ops:
        start, end = start10 * 100, (start10 + length10) * 100
        if op == "reserve":
            store.reserve(owner, resource, start, end)
            held.append((owner, resource, Kind.PHYSICAL, start, end + margin))
            held += [(owner, o, Kind.CONFLICTING, start, end + margin) for o in CONFLICTS[resource]]
        elif op == "block":
            store.block(owner, resource, start, end)
            held.append((owner, resource, Kind.BLOCK, start, end))
        elif op == "slow":
            store.slow(owner, resource, start, end)
            held.append((owner, resource, Kind.SLOW, start, end))
        elif op == "remove":
            store.remove_owner(owner)
            held = [h for h in held if h[0] != owner]
        elif op == "prune":
            store.prune(start)
            held = [h for h in held if h[4] > start]
        for r in CONFLICTS:  # read every resource so the caches are filled
            store.windows(r)
            store.windows(r, include_slow=True)
    for resource in CONFLICTS:
        for slow in (False, True):
            for ignore in ((), ("r1",)):
                kinds = {Kind.PHYSICAL, Kind.CONFLICTING, Kind.BLOCK} | (
                    {Kind.SLOW} if slow else set()
                )
                spans = sorted(
                    (s, e)
                    for o, r, k, s, e in held
                    if r == resource and k in kinds and o not in ignore
                )
                expected = usable_windows(spans, margin)
                assert store.windows(resource, include_slow=slow, ignore=ignore) == expected
        assert store.free_windows(resource) == store.windows(resource)
    for owner in ("r1", "r2", "h"):
        mine = sorted(
            (e.resource, e.kind, e.interval.start, e.interval.end) for e in store.entries(owner)
        )
        assert mine == sorted((r, k, s, e) for o, r, k, s, e in held if o == owner)


def _from(windows: Windows, t: int) -> list[tuple[int, int]]:
    """The windows as seen from time ``t`` on (what a plan starting at ``t`` can use): each
    clipped to start at ``t``, and those then inside another dropped (an interval that ended
    at ``t`` can leave an empty window at ``t`` beside the one that begins there)."""
    clipped = {
        (max(s, t), last)
        for s, last in zip(windows.starts, windows.lasts, strict=True)
        if last >= t
    }
    return sorted(
        w for w in clipped if not any(o[0] <= w[0] and w[1] <= o[1] for o in clipped if o != w)
    )


class _StopAfter:
    """A clock for ``prune``'s deadline: past it after ``reads`` reads."""

    def __init__(self, reads: int) -> None:
        self.reads = reads

    def __call__(self) -> float:
        self.reads -= 1
        return 1.0 if self.reads < 0 else 0.0


PART_PRUNES = st.lists(
    st.tuples(
        st.sampled_from(["reserve", "block", "slow", "remove", "prune", "read"]),
        st.sampled_from(["r1", "r2", "h"]),
        st.sampled_from(sorted(CONFLICTS)),
        st.integers(0, 50),
        st.integers(0, 20),
        st.integers(0, 12),  # clock reads before a prune's deadline passes
    ),
    max_size=40,
)


def _replay_cut_short(ops, full: ResourceTimelines, part: ResourceTimelines) -> int:
    """Apply ``ops`` (:data:`PART_PRUNES`) to both stores, ``full`` pruned in full and
    ``part`` with prunes stopped at a deadline after a few clock reads; after each op, check
    that both offer the same windows from the last prune time on. Returns that time."""
    now = 0
    for op, owner, resource, start10, length10, reads in ops:
        start, end = now + start10 * 100, now + (start10 + length10) * 100
        for store in (full, part):
            if op == "reserve":
                store.reserve(owner, resource, start, end)
            elif op == "block":
                store.block(owner, resource, start, end)
            elif op == "slow":
                store.slow(owner, resource, start, end)
            elif op == "remove":
                store.remove_owner(owner)
        if op == "prune":
            now = start  # prune times only move on, as the fleet's clock does
            full.prune(now)
            with (
                patch("services.fleet.timeline._PRUNE_CHECK_EVERY", 1),
                patch("services.fleet.timeline._PRUNE_POPS_PER_CHECK", 1),
                patch("services.fleet.timeline.time.perf_counter", _StopAfter(reads)),
            ):
                part.prune(now, deadline=0.5)
        for r in CONFLICTS:
            for slow in (False, True):
                assert _from(part.windows(r, include_slow=slow), now) == _from(
                    full.windows(r, include_slow=slow), now
                )
    return now


@settings(max_examples=150, deadline=None)
@given(PART_PRUNES, st.sampled_from([0, 100]))
def test_a_prune_stopped_at_its_deadline_changes_nothing_from_now_on(ops, margin):
    """A store whose prunes stop at a deadline (taking a few ended writes from the expiry heap
    and visiting a few timelines, the rest left for the next call) offers the same windows
    from the prune time on as one pruned in full, never fails to remove an owner, and is the
    same store once its pruning is finished."""
    full = ResourceTimelines(CONFLICTS, margin_ms=margin)
    part = ResourceTimelines(CONFLICTS, margin_ms=margin)
    now = _replay_cut_short(ops, full, part)
    part.prune(now)
    full.prune(now)
    assert not part.pruning
    for r in CONFLICTS:
        assert part.windows(r, include_slow=True) == full.windows(r, include_slow=True)
        assert part.windows(r) == full.windows(r)
    for owner in ("r1", "r2", "h"):
        assert sorted(part.entries(owner)) == sorted(full.entries(owner))


@settings(max_examples=150, deadline=None)
@given(PART_PRUNES, st.sampled_from([0, 100]), st.sampled_from([300, 1000]))
def test_expiry_buckets_forget_later_but_change_nothing_from_now_on(ops, margin, quantum):
    """A store with coarse expiry buckets (its prunes forget what ended by their time rounded
    down to the quantum, some of them stopped at a deadline) offers the same windows from
    each prune time on as an exact one, never fails to remove an owner, and is the same store
    as the exact one once both are pruned at a multiple of the quantum."""
    exact = ResourceTimelines(CONFLICTS, margin_ms=margin)
    coarse = ResourceTimelines(CONFLICTS, margin_ms=margin, expiry_quantum_ms=quantum)
    now = _replay_cut_short(ops, exact, coarse)
    later = now + (-now) % quantum  # the next multiple of the quantum
    coarse.prune(later)
    exact.prune(later)
    assert not coarse.pruning
    for r in CONFLICTS:
        assert coarse.windows(r, include_slow=True) == exact.windows(r, include_slow=True)
    for owner in ("r1", "r2", "h"):
        assert sorted(coarse.entries(owner)) == sorted(exact.entries(owner))
        coarse.remove_owner(owner)
    assert coarse.sizes()["intervals"] == 0


def test_a_replanned_owner_writes_into_the_buckets_it_has():
    """Removing an owner leaves its expiry entries; its next plan over the same time adds no
    entry (one per owner, kind and bucket), and a prune past them empties the heap."""
    store = ResourceTimelines(CONFLICTS, margin_ms=0, expiry_quantum_ms=5000)
    for _replan in range(20):
        store.remove_owner("r1")
        for i, resource in enumerate(("a", "a|b", "b", "b|c", "c")):
            store.reserve("r1", resource, i * 1000, i * 1000 + 900)  # all end by 5,000
    assert store.sizes()["writes_pending"] == 2  # physical, conflicting
    assert store.sizes()["intervals"] == 5 + sum(len(CONFLICTS[r]) for r in CONFLICTS)
    store.prune(9999)  # rounded down to 5,000: everything ended
    assert store.sizes() == dict.fromkeys(store.sizes(), 0)


def test_an_expiry_quantum_below_one_is_refused():
    with pytest.raises(ValueError, match="expiry_quantum_ms"):
        ResourceTimelines(CONFLICTS, expiry_quantum_ms=0)
