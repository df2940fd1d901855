"""An independent checker of reserved plans, for the planner tests.

It shares nothing with :mod:`services.fleet.timeline` or the planner's search: it takes the
plans' raw steps and the resource graph's conflict relation (the judge's definition), and
compares every pair of steps by brute force.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Protocol

from services.common.resources import ResourceGraph, is_lane


class StepLike(Protocol):
    """A plan step: a resource occupied for ``[enter_ms, exit_ms)``."""

    resource: str
    enter_ms: int
    exit_ms: int


@dataclass(frozen=True)
class Overlap:
    """Two owners in conflicting (or the same) resources at overlapping times."""

    owner_a: str
    resource_a: str
    owner_b: str
    resource_b: str
    start_ms: int
    end_ms: int


def _occupied(steps: Iterable[StepLike], margin_ms: int) -> list[tuple[str, int, int]]:
    return [(s.resource, s.enter_ms, s.exit_ms + margin_ms) for s in steps]


def overlaps(
    plans: Mapping[str, Sequence[StepLike]], graph: ResourceGraph, margin_ms: int
) -> list[Overlap]:
    """Every pair of steps of different owners, on the same or conflicting resources, whose
    intervals ``[enter, exit + margin)`` overlap."""
    found: list[Overlap] = []
    owners = sorted(plans)
    spans = {owner: _occupied(plans[owner], margin_ms) for owner in owners}
    for i, a in enumerate(owners):
        for b in owners[i + 1 :]:
            for ra, sa, ea in spans[a]:
                for rb, sb, eb in spans[b]:
                    if sa < eb and sb < ea and graph.in_conflict(ra, rb):
                        found.append(Overlap(a, ra, b, rb, max(sa, sb), min(ea, eb)))
    return found


def block_entries(
    steps: Sequence[StepLike], blocks: Iterable[tuple[str, int, int]], margin_ms: int
) -> list[tuple[str, int, int]]:
    """The hard blocks ``(resource, start, end)`` that a plan's steps (plus margin) overlap."""
    hit = []
    for resource, start, end in blocks:
        for r, s, e in _occupied(steps, margin_ms):
            if r == resource and s < end and start < e:
                hit.append((resource, start, end))
                break
    return hit


def shape_problems(
    steps: Sequence[StepLike],
    graph: ResourceGraph,
    start: str,
    start_ms: int,
    heading_to: str | None = None,
) -> list[str]:
    """What is wrong with a plan's shape: it must start on ``start`` at ``start_ms`` (a lane
    towards ``heading_to`` for a mid-lane start), alternate nodes and lanes along the graph,
    never go back in time, leave no gap between steps, and end on a node."""
    problems: list[str] = []
    if not steps:
        return ["no steps"]
    first = steps[0]
    if first.resource != start or first.enter_ms != start_ms:
        problems.append(f"starts with {first.resource}@{first.enter_ms}")
    if is_lane(steps[-1].resource):
        problems.append("ends on a lane")
    for i, step in enumerate(steps):
        if step.exit_ms < step.enter_ms:
            problems.append(f"step {i} exits before it enters")
        lane_expected = is_lane(first.resource) == (i % 2 == 0)
        if is_lane(step.resource) != lane_expected:
            problems.append(f"step {i} ({step.resource}) breaks the node/lane alternation")
    for i, (a, b) in enumerate(pairwise(steps)):
        if b.enter_ms != a.exit_ms:
            problems.append(f"steps {i} and {i + 1} do not meet in time")
        lane, node = (a, b) if is_lane(a.resource) else (b, a)
        if is_lane(lane.resource) and node.resource not in graph.ends[lane.resource]:
            problems.append(f"steps {i} and {i + 1} are not connected")
    if heading_to is not None and len(steps) > 1 and steps[1].resource != heading_to:
        problems.append(f"leaves its lane towards {steps[1].resource}, not {heading_to}")
    return problems
