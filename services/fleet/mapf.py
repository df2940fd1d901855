"""One-shot MAPF on MovingAI grids: prioritised SIPP, the benchmarking mode of the planner (pure).

``aisle plan`` (:mod:`services.fleet.mapf_cli`) plans the first N agents of a MovingAI ``.scen``
on its ``.map`` and writes the plans as JSON (:meth:`PlanResult.to_json`). The model is the
standard MAPF one (``/work/shared/data/README.md``, protocol (b)):

* **Grid.** The free cells of the map (``.``, ``G``, ``S``), 4-connected; one move or one wait
  takes one integer step. Cell ``(x, y)`` is column x, row y, as in the scen files.
* **Rules.** No two agents in one cell at the same step (vertex conflict), no two agents
  swapping cells in one step (edge conflict). An agent stays on its goal forever after its
  last arrival and keeps blocking it. Following (entering a cell at the step another agent
  leaves it) is allowed.
* **Prioritised planning.** Agents are planned one at a time, each against the reservations of
  those planned before it (:class:`Reservations`). An agent without a plan (e.g. its start is
  an earlier agent's goal and it cannot leave in time) is reported ``planned: false`` and
  reserves nothing, so it blocks nobody.
* **Single-agent search: SIPP** (:func:`sipp`), A* over ``(cell, safe interval)`` states with
  earliest-arrival labels (Phillips & Likhachev 2011; the free time windows of
  ``/work/shared/notes/planner.md``). The safe intervals of a cell are the free windows of its
  timeline in :class:`~services.fleet.timeline.ResourceTimelines` (one resource per cell,
  integer steps as the time unit, no clearance margin: half-open intervals that meet are
  exactly MAPF's "following is allowed"). Swaps are checked at transition time against the
  reserved directed moves. The goal test asks for the goal cell's last safe interval (the one
  that never ends), so an agent is never planned to stop where a later reservation passes.
  The heuristic is the BFS distance to the goal on the static grid (perfect without other
  agents, consistent with them), so each agent's plan is optimal given the earlier ones.
* **Ordering** (:data:`ORDERS`): the initial priority order, then *failed-first restarts*:
  while agents are left unplanned and time remains, the failed agents move to the front (in
  their previous relative order) and the whole instance is replanned; the best pass (most
  agents planned, then the lowest sum of costs) is kept. The default, ``shortest`` (shortest
  BFS distance first, ties in scen order) with restarts, is chosen on warehouse-10-20-10-2-1
  (``random`` scens, 60 s per instance): every order solves all instances up to N = 600 (first
  10 scens); at N = 700, shortest- and longest-first each solve 24/25 (scen order 9 of the
  first 10), and shortest-first has the lowest sum of costs (SoC / lower bound 1.09 against
  1.27 for scen order and 1.40 for longest-first at N = 400) and is the fastest to N = 600. See
  ``benchmarks/mapf.py``.
* **Figures.** ``sum_of_costs``: the sum over planned agents of the step at which each reaches
  its goal for the last time. ``lower_bound``: the sum over *all* agents of the 4-connected BFS
  distance from start to goal (not the scen's octile ``optimal_length``; an unreachable goal
  adds nothing), so ``sum_of_costs / lower_bound`` bounds the sub-optimality of a
  fully planned instance. ``runtime_s`` is wall-clock planning time, files not included.
"""

from __future__ import annotations

import bisect
import heapq
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from services.common.errors import AisleError
from services.common.importers import MOVINGAI_FREE, cell_id, read_grid
from services.fleet.timeline import FOREVER, ResourceTimelines

Cell = tuple[int, int]
"""A grid cell as ``(x, y)``: column and row, 0-based from the top-left."""
Visit = tuple[int, int, int | None]
"""One stay of a plan: ``(cell index, t_enter, t_exit)``; ``t_exit`` is None for the last."""
ORDERS = ("shortest", "longest", "scen")
"""Initial priority orders: shortest or longest BFS distance first (ties: scen order), scen."""
DEFAULT_ORDER = "shortest"
DEFAULT_TIME_LIMIT_S = 60.0
UNREACHABLE = np.iinfo(np.int32).max
"""The BFS distance of a cell that cannot reach the target."""
_DEADLINE_EVERY = 1024
"""Expansions between two clock reads in :func:`sipp`."""


class MapfError(AisleError, ValueError):
    """An invalid MovingAI map or scenario file, or agents that do not fit the map."""


class PlanningTimeout(AisleError):
    """A search ran past its deadline."""


@dataclass(frozen=True, slots=True)
class Task:
    """One agent of an instance: where it starts and where it must end up."""

    start: Cell
    goal: Cell


class Grid:
    """The free cells of a map, numbered row-major, and their 4-neighbours.

    ``free`` is an ``(H, W)`` boolean array (row y, column x).
    """

    def __init__(self, free: np.ndarray) -> None:
        self.height, self.width = free.shape
        rows, cols = np.nonzero(free)
        self.cells: list[Cell] = list(zip(cols.tolist(), rows.tolist(), strict=True))
        self.index: dict[Cell, int] = {cell: i for i, cell in enumerate(self.cells)}
        self.neighbours: list[tuple[int, ...]] = [
            tuple(
                j
                for nxt in ((x, y - 1), (x - 1, y), (x + 1, y), (x, y + 1))
                if (j := self.index.get(nxt)) is not None
            )
            for x, y in self.cells
        ]
        src = [i for i, ns in enumerate(self.neighbours) for _ in ns]
        dst = [j for ns in self.neighbours for j in ns]
        n = len(self.cells)
        self._adjacency = csr_matrix((np.ones(len(src)), (src, dst)), shape=(n, n))

    @classmethod
    def from_rows(cls, rows: Sequence[str]) -> Grid:
        """A grid from map rows (``.``, ``G``, ``S`` free; anything else an obstacle)."""
        if not rows or len({len(r) for r in rows}) != 1:
            raise MapfError("map rows must be non-empty and of equal length")
        free = np.array([[ch in MOVINGAI_FREE for ch in row] for row in rows], dtype=bool)
        return cls(free)

    @classmethod
    def from_file(cls, path: str | Path) -> Grid:
        """The grid of a MovingAI ``.map`` file."""
        return cls(np.isin(read_grid(path), list(MOVINGAI_FREE)))

    def __len__(self) -> int:
        return len(self.cells)

    def distances(self, targets: Sequence[int]) -> np.ndarray:
        """BFS distances, shape ``(len(targets), len(self))``, int32; :data:`UNREACHABLE` if none.

        The grid is undirected, so row k is also the distance *from* ``targets[k]``.
        """
        out = np.full((len(targets), len(self)), UNREACHABLE, dtype=np.int32)
        for lo in range(0, len(targets), 64):  # bounded float64 scratch on large maps
            chunk = shortest_path(
                self._adjacency, method="D", unweighted=True, indices=list(targets[lo : lo + 64])
            )
            finite = np.isfinite(chunk)
            out[lo : lo + 64][finite] = chunk[finite].astype(np.int32)
        return out


def read_scen(path: str | Path, agents: int, grid: Grid | None = None) -> list[Task]:
    """The first ``agents`` tasks of a MovingAI ``.scen`` file.

    Lines after ``version 1`` are ``bucket map W H sx sy gx gy optimal_length`` (tab
    separated). With ``grid``, W and H must match it and every start and goal must be free.
    Raises :class:`MapfError` naming the file and line.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="ascii").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise MapfError(f"{path}: cannot read scen file: {exc}") from exc
    if not lines or lines[0].split() != ["version", "1"]:
        raise MapfError(f"{path}:1: expected 'version 1'")
    body = [(n, line) for n, line in enumerate(lines[1:], start=2) if line.strip()]
    if agents < 0 or agents > len(body):
        raise MapfError(f"{path}: asked for {agents} agents, the file has {len(body)}")
    tasks = []
    for lineno, line in body[:agents]:
        parts = line.split("\t")
        if len(parts) != 9:
            raise MapfError(f"{path}:{lineno}: expected 9 tab-separated columns, got {len(parts)}")
        try:
            width, height, sx, sy, gx, gy = (int(p) for p in parts[2:8])
        except ValueError as exc:
            raise MapfError(f"{path}:{lineno}: bad integer column ({exc})") from exc
        task = Task((sx, sy), (gx, gy))
        if grid is not None:
            if (width, height) != (grid.width, grid.height):
                raise MapfError(
                    f"{path}:{lineno}: scen is for a {width}x{height} map, the map is "
                    f"{grid.width}x{grid.height}"
                )
            for what, cell in (("start", task.start), ("goal", task.goal)):
                if cell not in grid.index:
                    raise MapfError(f"{path}:{lineno}: {what} {cell} is not a free cell")
        tasks.append(task)
    return tasks


class Reservations:
    """What planned agents hold: a timeline per cell, and the directed moves they make.

    The cell timelines are a :class:`ResourceTimelines` (resource ``c{x}_r{y}``, time unit one
    step, margin 0; owner ``agent:<id>``), the record of who holds what. A plan's stay
    ``[t_enter, t_exit)`` is reserved as given, the last one to
    :data:`~services.fleet.timeline.FOREVER`. The safe intervals of a cell are its free windows,
    read from the timelines on first use and then kept up to date: a stay that lies inside one
    safe interval (every stay of a plan found by :func:`sipp`) splits it in place; any other
    stay makes the cell read its windows afresh. A move from cell a to b entering b at t is kept
    as :meth:`move_key`, so a swap check is a set lookup.
    """

    def __init__(self, grid: Grid) -> None:
        self.grid = grid
        self._names = [cell_id(x, y) for x, y in grid.cells]
        self.timelines = ResourceTimelines({name: () for name in self._names}, margin_ms=0)
        self.moves: set[int] = set()
        self._windows: dict[int, tuple[list[int], list[int]]] = {}

    def reserve(self, owner: str, path: Sequence[Visit]) -> None:
        """Reserve every stay and move of ``path`` for ``owner``."""
        for k, (cell, enter, exit_) in enumerate(path):
            leave = FOREVER if exit_ is None else exit_
            self.timelines.reserve(owner, self._names[cell], enter, leave)
            self._split(cell, enter, leave)
            if k:
                self.moves.add(self.move_key(path[k - 1][0], cell, enter))

    def _split(self, cell: int, enter: int, leave: int) -> None:
        """Take ``[enter, leave)`` out of the cached safe intervals of ``cell``."""
        found = self._windows.get(cell)
        if found is None:
            return
        starts, ends = found
        k = bisect.bisect_right(starts, enter) - 1
        if k < 0 or leave > ends[k]:  # not inside one safe interval: read the timeline again
            del self._windows[cell]
            return
        parts = [(s, e) for s, e in ((starts[k], enter), (leave, ends[k])) if s < e]
        starts[k : k + 1] = [s for s, _ in parts]
        ends[k : k + 1] = [e for _, e in parts]

    def move_key(self, a: int, b: int, t: int) -> int:
        """The key of a move from cell ``a`` to cell ``b`` that enters ``b`` at step ``t``."""
        n = len(self.grid)
        return (t * n + a) * n + b

    def windows(self, cell: int) -> tuple[list[int], list[int]]:
        """The safe intervals ``[start, end)`` of ``cell``: two sorted lists, starts and ends.

        The last end is :data:`FOREVER` unless the cell is held forever (then it is omitted).
        """
        found = self._windows.get(cell)
        if found is None:
            w = self.timelines.windows(self._names[cell])
            pairs = [(s, e) for s, e in zip(w.starts, w.lasts, strict=True) if s < e]
            found = self._windows[cell] = ([s for s, _ in pairs], [e for _, e in pairs])
        return found


def sipp(
    grid: Grid,
    reservations: Reservations,
    start: int,
    goal: int,
    heuristic: Sequence[int],
    deadline: float = math.inf,
) -> tuple[list[Visit] | None, int]:
    """The earliest-arrival plan from ``start`` (at step 0) to stay on ``goal`` forever.

    A* over ``(cell, safe interval)`` with earliest-arrival labels. From a state in cell c,
    interval ``[., end)``, entered at g, a move to neighbour c' enters it at
    ``t = max(g + 1, start(w'))`` for each safe interval w' of c' still open at g + 1, if
    ``t <= end`` (the agent waits in c until ``t - 1``) and the move does not swap with a
    reserved one. A swap at t means another agent enters c at t, so ``t = end`` and no later
    entry is possible either. ``heuristic[c]`` is a consistent lower bound of the steps from c
    to the goal (the BFS distance). Returns ``(plan or None, expansions)``; raises
    :class:`PlanningTimeout` once ``time.perf_counter()`` passes ``deadline``.
    """
    neighbours = grid.neighbours
    cached, windows = reservations._windows.get, reservations.windows
    moves = reservations.moves
    bisect_right, heappush, heappop = bisect.bisect_right, heapq.heappush, heapq.heappop
    n = len(grid)
    starts0, ends0 = windows(start)
    i0 = bisect_right(starts0, 0) - 1
    if i0 < 0 or ends0[i0] <= 0 or heuristic[start] == UNREACHABLE:
        return None, 0
    key0 = start + n * i0
    # labels by state key cell + n * interval; with a consistent heuristic a state's first
    # pop has its least arrival, so a popped entry later than its label is stale
    arrival = {key0: 0}
    parent = {key0: -1}
    heap = [(heuristic[start], 0, start, i0, ends0[i0])]
    expansions = 0
    while heap:
        _, neg_g, cell, i, end = heappop(heap)
        key = cell + n * i
        g = -neg_g
        if g > arrival[key]:
            continue
        if cell == goal and end == FOREVER:
            return _visits(key, arrival, parent, n), expansions
        expansions += 1
        if not expansions % _DEADLINE_EVERY and time.perf_counter() > deadline:
            raise PlanningTimeout(f"search from {start} to {goal} passed its deadline")
        earliest = g + 1
        for nxt in neighbours[cell]:
            s2, e2 = cached(nxt) or windows(nxt)
            # from the first interval still open at g + 1; t < e2[j] holds by construction
            for j in range(bisect_right(e2, earliest), len(s2)):
                t = s2[j] if s2[j] > earliest else earliest
                if t > end or (t * n + nxt) * n + cell in moves:  # move_key(nxt, cell, t)
                    break  # a swap at t means the other agent enters ``cell`` at t = end
                key2 = nxt + n * j
                if t < arrival.get(key2, FOREVER):
                    arrival[key2] = t
                    parent[key2] = key
                    heappush(heap, (t + heuristic[nxt], -t, nxt, j, e2[j]))
    return None, expansions


def _visits(key: int, arrival: dict[int, int], parent: dict[int, int], n: int) -> list[Visit]:
    """The plan ending in state ``key``, from the search's labels."""
    chain: list[tuple[int, int]] = []
    while key >= 0:
        chain.append((key % n, arrival[key]))
        key = parent[key]
    chain.reverse()
    visits: list[Visit] = [
        (cell, enter, chain[k + 1][1]) for k, (cell, enter) in enumerate(chain[:-1])
    ]
    visits.append((chain[-1][0], chain[-1][1], None))
    return visits


def cost(path: Sequence[Visit]) -> int:
    """The step at which ``path`` enters its last cell (the agent's cost)."""
    return path[-1][1]


@dataclass(slots=True)
class PlanResult:
    """The outcome of planning one instance."""

    grid: Grid
    paths: list[list[Visit] | None]
    """Per agent (scen order), its plan, or None when it has none."""
    runtime_s: float
    lower_bound: int
    order: str
    passes: int
    timed_out: bool
    expansions: int
    """Search expansions over every pass."""
    priorities: list[int]
    """The agent ids in the priority order of the kept pass."""

    @property
    def planned(self) -> int:
        """How many agents have a plan."""
        return sum(p is not None for p in self.paths)

    @property
    def sum_of_costs(self) -> int:
        """The sum of the planned agents' costs."""
        return sum(cost(p) for p in self.paths if p is not None)

    @property
    def makespan(self) -> int:
        """The largest cost of a planned agent (0 with none)."""
        return max((cost(p) for p in self.paths if p is not None), default=0)

    def to_json(self) -> dict[str, Any]:
        """The ``aisle plan`` output document (see :mod:`services.fleet.mapf_cli`)."""
        cells = self.grid.cells
        agents = [
            {
                "id": i,
                "planned": path is not None,
                "path": [[*cells[c], enter, exit_] for c, enter, exit_ in path or ()],
            }
            for i, path in enumerate(self.paths)
        ]
        return {
            "agents": agents,
            "runtime_s": round(self.runtime_s, 4),
            "sum_of_costs": self.sum_of_costs,
            "lower_bound": self.lower_bound,
            "planned": self.planned,
            "makespan": self.makespan,
            "order": self.order,
            "passes": self.passes,
            "timed_out": self.timed_out,
        }


def initial_order(distance: Sequence[int], order: str) -> list[int]:
    """The agent ids in the initial priority order ``order`` (one of :data:`ORDERS`).

    ``distance[i]`` is agent i's BFS distance from start to goal; ties keep the scen order.
    """
    ids = list(range(len(distance)))
    if order == "scen":
        return ids
    if order == "longest":
        return sorted(ids, key=lambda i: -distance[i])
    if order == "shortest":
        return sorted(ids, key=lambda i: distance[i])
    raise ValueError(f"unknown order {order!r}; expected one of {ORDERS}")


def prioritised_pass(
    grid: Grid,
    tasks: Sequence[Task],
    priorities: Sequence[int],
    heuristics: Callable[[int], Sequence[int]],
    deadline: float = math.inf,
) -> tuple[list[list[Visit] | None], bool, int]:
    """Plan the agents one by one in ``priorities`` order on a fresh reservation table.

    ``heuristics(i)`` is agent i's goal distance per cell. Returns the plans by agent id, whether
    the deadline cut the pass short (the agents not reached have no plan) and the expansions.
    """
    reservations = Reservations(grid)
    paths: list[list[Visit] | None] = [None] * len(tasks)
    expansions = 0
    for i in priorities:
        if time.perf_counter() > deadline:
            return paths, True, expansions
        task = tasks[i]
        try:
            path, count = sipp(
                grid,
                reservations,
                grid.index[task.start],
                grid.index[task.goal],
                heuristics(i),
                deadline,
            )
        except PlanningTimeout:
            return paths, True, expansions
        expansions += count
        if path is not None:
            reservations.reserve(f"agent:{i}", path)
            paths[i] = path
    return paths, False, expansions


def plan(
    grid: Grid,
    tasks: Sequence[Task],
    *,
    order: str = DEFAULT_ORDER,
    time_limit_s: float = DEFAULT_TIME_LIMIT_S,
    restarts: bool = True,
) -> PlanResult:
    """Plan ``tasks`` on ``grid`` by prioritised SIPP within ``time_limit_s`` (wall clock).

    ``order``: the initial priority order (:data:`ORDERS`). ``restarts``: after a pass that
    leaves agents unplanned, move them to the front and replan, until all are planned, the
    time is up or an order repeats; the best pass is kept (most planned, then lowest sum of
    costs). Start and goal cells must be free cells of ``grid``.
    """
    started = time.perf_counter()
    deadline = started + time_limit_s
    goals = sorted({grid.index[t.goal] for t in tasks})
    rows = grid.distances(goals)
    row_of_goal = {g: k for k, g in enumerate(goals)}
    row_of = [row_of_goal[grid.index[t.goal]] for t in tasks]

    def heuristics(i: int) -> list[int]:
        return rows[row_of[i]].tolist()  # a list indexes faster than an array in the search

    distance = [int(rows[row_of[i], grid.index[t.start]]) for i, t in enumerate(tasks)]
    lower_bound = sum(d for d in distance if d != UNREACHABLE)
    priorities = initial_order(distance, order)
    best: tuple[list[list[Visit] | None], list[int]] | None = None
    best_score = (-1, 0)
    seen: set[tuple[int, ...]] = set()
    passes = expansions = 0
    timed_out = False
    while True:
        seen.add(tuple(priorities))
        paths, timed_out, count = prioritised_pass(grid, tasks, priorities, heuristics, deadline)
        passes += 1
        expansions += count
        planned = sum(p is not None for p in paths)
        score = (planned, -sum(cost(p) for p in paths if p is not None))
        if score > best_score:
            best, best_score = (paths, list(priorities)), score
        failed = [i for i in priorities if paths[i] is None]
        if not failed or timed_out or not restarts:
            break
        priorities = failed + [i for i in priorities if paths[i] is not None]
        if tuple(priorities) in seen:
            break
    assert best is not None
    return PlanResult(
        grid=grid,
        paths=best[0],
        runtime_s=time.perf_counter() - started,
        lower_bound=lower_bound,
        order=order,
        passes=passes,
        timed_out=timed_out,
        expansions=expansions,
        priorities=best[1],
    )


def plan_files(
    map_path: str | Path,
    scen_path: str | Path,
    agents: int,
    *,
    order: str = DEFAULT_ORDER,
    time_limit_s: float = DEFAULT_TIME_LIMIT_S,
    restarts: bool = True,
) -> PlanResult:
    """Load a MovingAI map and the first ``agents`` tasks of a scen, and :func:`plan` them.

    The runtime covers planning only (not reading the files).
    """
    grid = Grid.from_file(map_path)
    tasks = read_scen(scen_path, agents, grid)
    return plan(grid, tasks, order=order, time_limit_s=time_limit_s, restarts=restarts)
