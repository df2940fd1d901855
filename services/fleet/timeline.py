"""Owner-tagged interval timelines of the resource graph (pure: no zenoh).

Times are integer milliseconds and every interval is half-open, ``[start, end)``. Each resource
has up to four timelines (:class:`Kind`):

* ``physical``: who occupies the resource;
* ``conflicting``: the resource is unusable because a resource that conflicts with it is
  occupied. :meth:`ResourceTimelines.reserve` writes both at once: reserving ``[a, b)`` on ``r``
  writes ``physical(r)`` and ``conflicting(r')`` for every ``r'`` in ``conflicts[r]``;
* ``block``: hard blocks, e.g. safety region 2 around a human (owner ``"human:h1"``) or a
  robot; robots are never planned into them;
* ``slow``: safety region 3, where robots must drive slowly (a speed limit, not a block).

**Clearance margin.** Half-open intervals that merely meet would let a robot enter a resource
the very millisecond another one leaves it (zero-gap tailgating), and robots run a few control
cycles late. Every reservation therefore extends ``margin_ms`` past the step's exit:
reserving the step ``[enter, exit)`` writes ``[enter, exit + margin)``. Blocks and slow zones
are written as given.

**Windows.** The free windows of a resource are the maximal gaps of the union of its physical,
conflicting and block intervals (plus its slow intervals for a fast traversal), ignoring the
intervals of given owners (the agent being planned). :class:`Windows` stores them as the
*usable* ranges: a step ``[enter, exit)`` can be reserved iff ``start <= enter`` and
``exit <= last`` for one window, i.e. ``exit + margin`` does not pass the gap's end.

An owner index (``owner -> [(resource, kind, interval)]``) makes removing an owner's
intervals O(plan length), and an expiry heap makes forgetting the past O(what ended), not
O(resources in use): on a 55k-node map with 800 robots, walking every timeline took 0.75 s
per prune.

**Expiry buckets.** The heap has one entry per owner, kind and *bucket*: the writes whose
intervals end within the same ``expiry_quantum_ms`` (the entry's time is the bucket's end,
the end rounded up to a multiple of the quantum; the entry lists the resources written). A
prune forgets what ends by ``before_ms`` rounded down to a multiple of the quantum, so an
interval ends by that time exactly when its bucket does, and the writes a prune takes from
the heap name every timeline that has something to forget. Removing an owner leaves its
heap entries in place (they are taken, finding nothing, when their bucket ends), and the
owner's next writes into the same buckets go to the same entries. With one entry per write
instead (a quantum of 1 ms), the heap of a 900 s run at 800 robots grew to 765,000 entries
(about 130 MB) while the intervals held stayed near 700,000: every replan left a whole
plan's writes behind, until their ends.
"""

from __future__ import annotations

import bisect
import heapq
import itertools
import time
from collections import defaultdict
from collections.abc import Collection, Iterable, Iterator, Mapping
from enum import StrEnum
from typing import NamedTuple

FOREVER = 2**62
"""A time later than any real one (ms): the end of the last window of every resource."""

DEFAULT_MARGIN_MS = 1000
"""Default clearance margin added past every reserved step's exit (``docs/planner.md``: robots
run up to ~0.3 s late, the simulator judges in 0.1 s cycles, and its obstacle sensors brake a
robot that comes within 3 m of a node another robot is still driving away from)."""


class Kind(StrEnum):
    """The timelines a resource has."""

    PHYSICAL = "physical"
    CONFLICTING = "conflicting"
    BLOCK = "block"
    SLOW = "slow"


BUSY_KINDS = (Kind.PHYSICAL, Kind.CONFLICTING, Kind.BLOCK)
"""The timelines a robot must keep out of."""

_KINDS = tuple(Kind)
_CODES = {kind: code for code, kind in enumerate(_KINDS)}
_PRUNE_CHECK_EVERY = 64  # timelines a deadline-bound prune visits between two clock reads
_PRUNE_POPS_PER_CHECK = 1024  # expiry entries it takes between two clock reads
DEFAULT_EXPIRY_QUANTUM_MS = 1
"""The default expiry bucket (see "Expiry buckets"): exact; the fleet's table uses
:attr:`services.fleet.planner.PlannerConfig.expiry_quantum_ms`."""


class Interval(NamedTuple):
    """An owner's half-open interval ``[start, end)`` in milliseconds."""

    start: int
    end: int
    owner: str


class Entry(NamedTuple):
    """One interval an owner holds: where, on which timeline, when."""

    resource: str
    kind: Kind
    interval: Interval


class Windows(NamedTuple):
    """Usable free windows of a resource, sorted and disjoint.

    A step ``[enter, exit)`` fits window ``i`` iff ``starts[i] <= enter`` and
    ``exit <= lasts[i]`` (``lasts[i]`` is the gap's end minus the margin).
    """

    starts: list[int]
    lasts: list[int]


ALWAYS_FREE = Windows([-FOREVER], [FOREVER])
"""The windows of a resource nobody uses."""


class Timeline:
    """Intervals of one resource and kind, sorted by ``(start, end, owner)``; overlaps allowed."""

    __slots__ = ("_items", "_longest")

    def __init__(self) -> None:
        self._items: list[Interval] = []
        self._longest = 0

    def add(self, interval: Interval) -> None:
        """Insert ``interval`` (kept sorted; O(log n) search plus the list insert)."""
        if interval.end < interval.start:
            raise ValueError(f"interval ends before it starts: {interval}")
        bisect.insort(self._items, interval)
        self._longest = max(self._longest, interval.end - interval.start)

    def remove(self, interval: Interval) -> None:
        """Remove one occurrence of ``interval``; KeyError if it is not there."""
        i = bisect.bisect_left(self._items, interval)
        if i == len(self._items) or self._items[i] != interval:
            raise KeyError(interval)
        del self._items[i]

    def overlapping(self, start: int, end: int) -> Iterator[Interval]:
        """The intervals that overlap ``[start, end)``, in order."""
        items = self._items
        i = bisect.bisect_left(items, (start - self._longest,))
        for interval in items[i:]:
            if interval.start >= end:
                break
            if interval.end > start:
                yield interval

    def prune(self, before_ms: int) -> list[Interval]:
        """Drop the intervals that end at or before ``before_ms``; returns them."""
        items = self._items
        # Only intervals starting by ``before_ms`` can end by it: the sorted prefix.
        prefix = bisect.bisect_left(items, (before_ms + 1,))
        gone = [iv for iv in items[:prefix] if iv.end <= before_ms]
        if gone:
            items[:prefix] = [iv for iv in items[:prefix] if iv.end > before_ms]
            # The longest can only have shrunk if one of that length went.
            if any(iv.end - iv.start == self._longest for iv in gone):
                self._longest = max((iv.end - iv.start for iv in items), default=0)
        return gone

    def __iter__(self) -> Iterator[Interval]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)


def usable_windows(intervals: Iterable[tuple[int, int]], margin_ms: int) -> Windows:
    """The usable windows left free by ``intervals`` (``(start, end)`` pairs sorted by start).

    A gap ``[g0, g1)`` yields the window ``(g0, g1 - margin_ms)`` when that is not empty: a
    step entering at ``g0`` or later and leaving by ``g1 - margin_ms`` fits with its margin
    (with no margin, two meeting intervals leave room for a zero-length step between them).
    """
    return _gaps(intervals, margin_ms)


def _gaps(intervals: Iterable[tuple[int, int] | Interval], margin_ms: int) -> Windows:
    """:func:`usable_windows` of sorted sequences whose first two items are start and end
    (pairs, or :class:`Interval` s straight from a timeline)."""
    starts: list[int] = []
    lasts: list[int] = []
    cursor = -FOREVER
    for interval in intervals:
        start = interval[0]
        if start - margin_ms >= cursor:
            if starts and starts[-1] == cursor:  # after an empty interval at the cursor
                if lasts[-1] < start - margin_ms:
                    lasts[-1] = start - margin_ms
            else:
                starts.append(cursor)
                lasts.append(start - margin_ms)
        end = interval[1]
        if end > cursor:
            cursor = end
    if starts and starts[-1] == cursor:
        lasts[-1] = FOREVER
    else:
        starts.append(cursor)
        lasts.append(FOREVER)
    return Windows(starts, lasts)


def _entry_end(entry: tuple[str, int, int, int]) -> int:
    return entry[3]


class _Written:
    """The resources one owner wrote on one kind of timeline within one expiry bucket: single
    resources, and collections of them (conflict sets, referenced)."""

    __slots__ = ("groups", "single")

    def __init__(self) -> None:
        self.single: list[str] = []
        self.groups: list[Collection[str]] = []


class ResourceTimelines:
    """The timelines of every resource, an owner index and a window cache.

    ``conflicts`` maps each resource to the resources it conflicts with (not itself), e.g.
    :attr:`services.common.resources.ResourceGraph.conflicts`.

    Besides the per-kind timelines, every resource keeps one sorted list of all its busy
    (physical, conflicting, block) intervals, so its windows are one pass over that list.
    """

    def __init__(
        self,
        conflicts: Mapping[str, Collection[str]],
        margin_ms: int = DEFAULT_MARGIN_MS,
        expiry_quantum_ms: int = DEFAULT_EXPIRY_QUANTUM_MS,
    ) -> None:
        if margin_ms < 0:
            raise ValueError(f"margin_ms must be >= 0, got {margin_ms}")
        if expiry_quantum_ms < 1:
            raise ValueError(f"expiry_quantum_ms must be >= 1, got {expiry_quantum_ms}")
        self.conflicts = conflicts
        self.margin_ms = margin_ms
        self.expiry_quantum_ms = expiry_quantum_ms
        self._lines: dict[tuple[str, Kind], Timeline] = {}
        self._busy: dict[str, list[Interval]] = {}
        # owner -> [(resource, kind code, start, end)]: only ints and strings, so the garbage
        # collector stops tracking them (a large table holds millions).
        self._entries: dict[str, list[tuple[str, int, int, int]]] = defaultdict(list)
        self._plain: dict[str, Windows] = {}
        self._with_slow: dict[str, Windows] = {}
        self._used: dict[Kind, set[str]] = {kind: set() for kind in Kind}
        # (bucket end, tie-break, kind code, resources written, owner) per owner, kind and
        # bucket, earliest first; ``_buckets`` finds the entry still open for more writes.
        # The resources are kept as written: single resources, and the conflict sets of
        # reservations by reference (a reservation writes the conflicting timeline of every
        # resource near the one reserved). An entry can outlive its intervals (removed
        # owners); prune skips what is gone.
        self._expiry: list[tuple[int, int, int, _Written, str]] = []
        self._buckets: dict[tuple[str, int, int], _Written] = {}
        # Owners whose entries may not be sorted by end (written out of order: blocks).
        self._unsorted: set[str] = set()
        # Timelines a prune stopped at its deadline has still to visit.
        self._due: set[tuple[str, Kind]] = set()
        self._popping = False  # a prune stopped taking ended writes from the expiry heap
        self._writes = itertools.count()

    # writing -------------------------------------------------------------------------------
    def reserve(self, owner: str, resource: str, enter_ms: int, exit_ms: int) -> None:
        """Reserve the step ``[enter_ms, exit_ms)`` of ``owner`` on ``resource``.

        Writes ``[enter_ms, exit_ms + margin)`` on the resource's physical timeline and on the
        conflicting timeline of every resource it conflicts with. No check is made here.
        """
        interval = Interval(enter_ms, exit_ms + self.margin_ms, owner)
        self._add(resource, Kind.PHYSICAL, interval)
        self._add_busy(self.conflicts[resource], Kind.CONFLICTING, interval)

    def block(self, owner: str, resource: str, start_ms: int, end_ms: int) -> None:
        """Hard-block ``resource`` for ``[start_ms, end_ms)`` (safety regions 1 and 2)."""
        self._add(resource, Kind.BLOCK, Interval(start_ms, end_ms, owner))

    def slow(self, owner: str, resource: str, start_ms: int, end_ms: int) -> None:
        """Mark ``resource`` as a slow zone for ``[start_ms, end_ms)`` (safety region 3)."""
        self._add(resource, Kind.SLOW, Interval(start_ms, end_ms, owner))

    def unreserve(self, owner: str, resource: str, enter_ms: int, exit_ms: int) -> None:
        """Remove one step that :meth:`reserve` wrote (its physical interval and its
        conflicting ones); KeyError, changing nothing, if ``owner`` does not hold it."""
        interval = Interval(enter_ms, exit_ms + self.margin_ms, owner)
        written = [(resource, Kind.PHYSICAL)]
        written += [(other, Kind.CONFLICTING) for other in self.conflicts[resource]]
        entries = self._entries.get(owner, [])
        wanted = [(r, _CODES[kind], interval.start, interval.end) for r, kind in written]
        positions = []
        for entry in wanted:
            try:
                positions.append(entries.index(entry))
            except ValueError:
                raise KeyError(interval) from None
        for i in sorted(positions, reverse=True):
            del entries[i]
        for r, kind in written:
            line = self._lines[r, kind]
            line.remove(interval)
            if not len(line):
                self._used[kind].discard(r)
                del self._lines[r, kind]
            busy = self._busy[r]
            del busy[bisect.bisect_left(busy, interval)]
            if not busy:
                del self._busy[r]
            self._invalidate(r)

    def remove_owner(self, owner: str) -> int:
        """Remove every interval of ``owner`` (all kinds); returns how many were removed."""
        entries = self._entries.pop(owner, [])
        self._unsorted.discard(owner)
        plain, with_slow, lines, used, all_busy = (
            self._plain,
            self._with_slow,
            self._lines,
            self._used,
            self._busy,
        )
        bisect_left = bisect.bisect_left
        slow = Kind.SLOW
        for resource, code, start, end in entries:
            kind = _KINDS[code]
            # A plain tuple sorts and compares like the Interval it stands for, and is cheaper
            # to build (an owner's removal is a few hundred of these).
            interval = (start, end, owner)
            line = lines[resource, kind]
            items = line._items
            i = bisect_left(items, interval)
            if i == len(items) or items[i] != interval:
                raise KeyError(Interval(start, end, owner))
            del items[i]
            if not items:
                used[kind].discard(resource)
                del lines[resource, kind]
            if kind is not slow:
                busy = all_busy[resource]
                del busy[bisect_left(busy, interval)]
                if not busy:
                    del all_busy[resource]
                plain.pop(resource, None)
            with_slow.pop(resource, None)
        return len(entries)

    def prune(self, before_ms: int, deadline: float | None = None) -> int:
        """Forget every interval that ends at or before ``before_ms`` rounded down to a
        multiple of :attr:`expiry_quantum_ms` (see "Expiry buckets"); returns the count.

        Only the timelines written by something that has ended since the last prune are
        visited (the expiry heap); emptied timelines are dropped. With a
        :func:`time.perf_counter` ``deadline``, the timelines not yet visited when it passes
        stay due (:attr:`pruning`) and the next call visits them first, at its own
        ``before_ms``: at 800 robots the 15 s between two prunes left up to 2 s of work, a
        fleet cycle standing still. What is left holds only intervals that have ended, which
        no plan starting now can meet: it costs memory and reading time, not correctness.

        Each call first takes the writes that ended from the expiry heap and drops the ended
        entries of the owner index of every owner they name; only a call that has taken every
        write ending by ``before_ms`` goes on to visit the due timelines. So an interval leaves
        its owner's entries no later than its timeline, and :meth:`remove_owner` finds every
        interval its entries name."""
        before_ms -= before_ms % self.expiry_quantum_ms
        expiry, lines, all_busy, entries = self._expiry, self._lines, self._busy, self._entries
        due, buckets = self._due, self._buckets
        owners: set[str] = set()
        clock = time.perf_counter
        popped = 0
        pop = heapq.heappop
        while expiry and expiry[0][0] <= before_ms:
            if deadline is not None and not popped % _PRUNE_POPS_PER_CHECK and clock() > deadline:
                self._popping = True
                break
            popped += 1
            end, _n, code, written, owner = pop(expiry)
            if buckets.get((owner, code, end)) is written:
                del buckets[owner, code, end]
            kind = _KINDS[code]
            due.update((resource, kind) for resource in written.single)
            for resources in written.groups:
                due.update((resource, kind) for resource in resources)
            owners.add(owner)
        else:
            self._popping = False
        # An entry goes exactly when its interval does: when it ends by ``before_ms``. A
        # robot's entries are in the order of its plan's steps, whose ends never decrease:
        # the prefix that ended goes (a scan of every entry of every robot was a fifth of
        # the pruning at 800 robots); others' (blocks in any order) are filtered.
        unsorted = self._unsorted
        for owner in owners:
            held = entries.get(owner)
            if held is None:
                continue
            if owner in unsorted:
                held[:] = [e for e in held if e[3] > before_ms]
            else:
                del held[: bisect.bisect_right(held, before_ms, key=_entry_end)]
            if not held:
                del entries[owner]
                unsorted.discard(owner)
        count = visited = 0
        if self._popping:
            return count  # timelines are visited once every write that ended is taken
        while due:
            if deadline is not None and not visited % _PRUNE_CHECK_EVERY and clock() > deadline:
                break
            visited += 1
            key = due.pop()
            line = lines.get(key)
            if line is None:
                continue
            dropped = line.prune(before_ms)
            if not dropped:
                continue
            count += len(dropped)
            resource, kind = key
            self._invalidate(resource)
            if not len(line):
                self._used[kind].discard(resource)
                del lines[key]
            busy = all_busy.get(resource)
            if kind is not Kind.SLOW and busy:
                # Only intervals starting by ``before_ms`` can end by it: the sorted prefix.
                prefix = bisect.bisect_left(busy, (before_ms + 1,))
                busy[:prefix] = [iv for iv in busy[:prefix] if iv.end > before_ms]
                if not busy:
                    del all_busy[resource]
        return count

    @property
    def pruning(self) -> bool:
        """Whether a prune stopped at its deadline left ended writes or timelines to visit."""
        return self._popping or bool(self._due)

    def sizes(self) -> dict[str, int]:
        """How much the table holds, for health reports: ``timelines`` (per resource and
        kind), ``owners``, ``intervals`` (in the owner index: one per interval written),
        ``writes_pending`` (the expiry heap, removed owners' writes included until they
        end) and ``prune_due`` (timelines a prune cut short still has to visit)."""
        return {
            "timelines": len(self._lines),
            "owners": len(self._entries),
            "intervals": sum(len(held) for held in self._entries.values()),
            "writes_pending": len(self._expiry),
            "prune_due": len(self._due),
        }

    def _add(self, resource: str, kind: Kind, interval: Interval) -> None:
        line = self._lines.get((resource, kind))
        if line is None:
            line = self._lines[resource, kind] = Timeline()
        line.add(interval)
        self._used[kind].add(resource)
        code = _CODES[kind]
        entries = self._entries[interval.owner]
        if entries and entries[-1][3] > interval.end:
            self._unsorted.add(interval.owner)
        entries.append((resource, code, interval.start, interval.end))
        self._written(interval.owner, code, interval.end).single.append(resource)
        if kind is not Kind.SLOW:
            busy = self._busy.get(resource)
            if busy is None:
                busy = self._busy[resource] = []
            bisect.insort(busy, interval)
            self._plain.pop(resource, None)
        self._with_slow.pop(resource, None)

    def _add_busy(self, resources: Collection[str], kind: Kind, interval: Interval) -> None:
        """:meth:`_add` of one busy (not slow) ``interval`` to each of ``resources``, in order
        (the same writes, with the lookups hoisted out of the loop: a reservation writes the
        conflicting timeline of every resource near the one reserved)."""
        lines, busy_lists, plain, with_slow = self._lines, self._busy, self._plain, self._with_slow
        used = self._used[kind]
        entries = self._entries[interval.owner]
        code = _CODES[kind]
        start, end = interval.start, interval.end
        if end < start:
            raise ValueError(f"interval ends before it starts: {interval}")
        length = end - start
        if entries and entries[-1][3] > end:
            self._unsorted.add(interval.owner)
        insort = bisect.insort
        for resource in resources:
            line = lines.get((resource, kind))
            if line is None:
                line = lines[resource, kind] = Timeline()
            insort(line._items, interval)
            if length > line._longest:
                line._longest = length
            used.add(resource)
            entries.append((resource, code, start, end))
            busy = busy_lists.get(resource)
            if busy is None:
                busy = busy_lists[resource] = []
            insort(busy, interval)
            plain.pop(resource, None)
            with_slow.pop(resource, None)
        if resources:
            self._written(interval.owner, code, end).groups.append(resources)

    def _written(self, owner: str, code: int, end_ms: int) -> _Written:
        """The expiry entry of ``owner``'s writes of kind ``code`` ending by ``end_ms``'s
        bucket (pushed on the heap when the bucket's first write comes)."""
        quantum = self.expiry_quantum_ms
        bucket = -(-end_ms // quantum) * quantum
        key = (owner, code, bucket)
        found = self._buckets.get(key)
        if found is None:
            found = self._buckets[key] = _Written()
            heapq.heappush(self._expiry, (bucket, next(self._writes), code, found, owner))
        return found

    def _invalidate(self, resource: str) -> None:
        self._plain.pop(resource, None)
        self._with_slow.pop(resource, None)

    # reading -------------------------------------------------------------------------------
    def entries(self, owner: str) -> list[Entry]:
        """The intervals ``owner`` holds (a copy)."""
        return [
            Entry(resource, _KINDS[code], Interval(start, end, owner))
            for resource, code, start, end in self._entries.get(owner, ())
        ]

    def owners(self) -> set[str]:
        """Every owner holding at least one interval."""
        return set(self._entries)

    def resources_of(self, owners: Iterable[str]) -> set[str]:
        """The resources on which any of ``owners`` holds an interval."""
        return {e[0] for owner in owners for e in self._entries.get(owner, ())}

    def timeline(self, resource: str, kind: Kind) -> list[Interval]:
        """The intervals of one timeline of ``resource``, sorted (a copy)."""
        line = self._lines.get((resource, kind))
        return list(line) if line is not None else []

    def resources_with(self, kind: Kind) -> frozenset[str]:
        """The resources with at least one interval on their ``kind`` timeline."""
        return frozenset(self._used[kind])

    def has(self, resource: str, kind: Kind) -> bool:
        """Whether ``resource`` has any interval on its ``kind`` timeline."""
        return resource in self._used[kind]

    def overlapping(
        self, resource: str, start_ms: int, end_ms: int, kinds: Iterable[Kind] = BUSY_KINDS
    ) -> list[Interval]:
        """The intervals of ``kinds`` on ``resource`` that overlap ``[start_ms, end_ms)``."""
        found: list[Interval] = []
        for kind in kinds:
            line = self._lines.get((resource, kind))
            if line is not None:
                found.extend(line.overlapping(start_ms, end_ms))
        return found

    def is_free(
        self, resource: str, enter_ms: int, exit_ms: int, ignore: Collection[str] = ()
    ) -> bool:
        """Whether the step ``[enter_ms, exit_ms)`` (plus margin) can be reserved on ``resource``
        without overlapping a physical, conflicting or block interval of another owner."""
        end = exit_ms + self.margin_ms
        return all(iv.owner in ignore for iv in self.overlapping(resource, enter_ms, end))

    def free_windows(self, resource: str) -> Windows:
        """The usable free windows of ``resource`` counting every owner and no slow zone:
        :meth:`windows` without options, its fast path (cached until the resource changes)."""
        found = self._plain.get(resource)
        if found is None:
            busy = self._busy.get(resource)
            found = _gaps(busy, self.margin_ms) if busy else ALWAYS_FREE
            self._plain[resource] = found
        return found

    def window_cache(self) -> dict[str, Windows]:
        """The cache behind :meth:`free_windows`, by resource: a search may read it directly
        and store what :meth:`free_windows` returns; it drops resources as they change."""
        return self._plain

    def windows(
        self,
        resource: str,
        *,
        ignore: Collection[str] = (),
        extra: Iterable[tuple[int, int]] = (),
        include_slow: bool = False,
        min_duration_ms: int = 0,
    ) -> Windows:
        """The usable free windows of ``resource`` (see :class:`Windows`).

        ``ignore``: owners whose intervals do not count (the agent being planned).
        ``extra``: additional busy ``(start, end)`` intervals for this query only.
        ``include_slow``: treat slow-zone intervals as busy too (for a fast traversal).
        ``min_duration_ms``: keep only windows that can hold a step at least this long.
        Queries without ``ignore`` and ``extra`` are cached until the resource changes.
        """
        extra = list(extra)
        if not ignore and not extra and not include_slow:
            found = self.free_windows(resource)
        else:
            cacheable = not ignore and not extra
            found = self._with_slow.get(resource) if cacheable else None
            if found is None:
                spans: list[tuple[int, int] | Interval] = list(self._busy.get(resource, ()))
                if include_slow:
                    line = self._lines.get((resource, Kind.SLOW))
                    if line is not None:
                        spans.extend(line)
                if ignore:
                    spans = [iv for iv in spans if iv[2] not in ignore]  # type: ignore[misc]
                spans.extend(extra)
                if include_slow or extra:
                    spans.sort()
                found = _gaps(spans, self.margin_ms)
                if cacheable:
                    self._with_slow[resource] = found
        if min_duration_ms > 0:
            pairs = [
                (s, last)
                for s, last in zip(found.starts, found.lasts, strict=True)
                if last - s >= min_duration_ms
            ]
            found = Windows([s for s, _ in pairs], [last for _, last in pairs])
        return found
