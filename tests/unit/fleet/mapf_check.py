"""An independent validity checker for ``aisle plan`` output (MAPF rules; no planner code).

Written from the rules alone, so it shares no code with :mod:`services.fleet.mapf`: its own
map and scen readers, its own BFS, and a brute-force expansion of every plan to one position
per step. :func:`check` returns the list of problems found (empty when the output is valid):

* the document has one entry per agent, ids ``0..N-1`` in order, and the reported ``planned``,
  ``sum_of_costs`` and ``lower_bound`` match the paths and the instance;
* a planned path starts at the agent's start at step 0 and ends on its goal with
  ``t_exit = null``; every stay is a free in-map cell with integer times,
  ``t_exit > t_enter``, the next stay entering at the previous ``t_exit``; consecutive cells
  are 4-neighbours (or the same cell: a wait);
* an unplanned agent has an empty path and is ignored (it blocks nobody);
* no two planned agents share a cell at any step, none swap cells in one step, and an agent
  sits on its goal from its last arrival on (checked to the largest arrival, after which
  nobody moves).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

XY = tuple[int, int]
Task = tuple[XY, XY]
"""An agent's ``(start, goal)``, each ``(x, y)``."""


def read_map(path: str | Path) -> list[str]:
    """The rows of a MovingAI ``.map`` (the lines after the ``map`` header line)."""
    lines = Path(path).read_text().splitlines()
    height = int(next(ln.split()[1] for ln in lines if ln.startswith("height")))
    first = next(k for k, ln in enumerate(lines) if ln.strip() == "map") + 1
    return lines[first : first + height]


def read_tasks(path: str | Path, agents: int) -> list[Task]:
    """The ``(start, goal)`` of the first ``agents`` lines of a ``.scen`` after ``version 1``."""
    rows = [ln.split("\t") for ln in Path(path).read_text().splitlines()[1:] if ln.strip()]
    return [((int(r[4]), int(r[5])), (int(r[6]), int(r[7]))) for r in rows[:agents]]


def is_free(rows: Sequence[str], cell: XY) -> bool:
    """Whether ``(x, y)`` is inside the map and on ``.``, ``G`` or ``S``."""
    x, y = cell
    return 0 <= y < len(rows) and 0 <= x < len(rows[y]) and rows[y][x] in ".GS"


def bfs_distance(rows: Sequence[str], start: XY, goal: XY) -> int | None:
    """The 4-connected shortest path length from ``start`` to ``goal`` (None if unreachable)."""
    seen = {start: 0}
    queue = deque([start])
    while queue:
        x, y = queue.popleft()
        if (x, y) == goal:
            return seen[goal]
        for nxt in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
            if nxt not in seen and is_free(rows, nxt):
                seen[nxt] = seen[(x, y)] + 1
                queue.append(nxt)
    return None


def _positions(path: list[list[Any]], horizon: int) -> list[XY]:
    """The cell of a (checked) path at each step ``0..horizon``."""
    out: list[XY] = []
    for x, y, enter, exit_ in path:
        until = horizon + 1 if exit_ is None else exit_
        out.extend((x, y) for _ in range(enter, until))
    return out[: horizon + 1]


def _path_problems(rows: Sequence[str], task: Task, agent: dict[str, Any]) -> list[str]:
    """What is wrong with one planned agent's path on its own."""
    aid, path = agent.get("id"), agent.get("path")
    if not isinstance(path, list) or not path:
        return [f"agent {aid}: planned but the path is empty"]
    problems = []
    for k, stay in enumerate(path):
        if not (isinstance(stay, list) and len(stay) == 4):
            return [f"agent {aid}: stay {k} is not [x, y, t_enter, t_exit]: {stay!r}"]
        x, y, enter, exit_ = stay
        last = k == len(path) - 1
        ints = all(type(v) is int for v in (x, y, enter)) and (
            exit_ is None if last else type(exit_) is int
        )
        if not ints:
            return [f"agent {aid}: stay {k} has non-integer fields or a bad t_exit: {stay!r}"]
        if not is_free(rows, (x, y)):
            problems.append(f"agent {aid}: stay {k} at {(x, y)} is not a free cell")
        if not last and exit_ <= enter:
            problems.append(f"agent {aid}: stay {k} leaves at {exit_} <= its entry {enter}")
        if k == 0 and enter != 0:
            problems.append(f"agent {aid}: the path starts at step {enter}, not 0")
        if k:
            px, py, _, pexit = path[k - 1]
            if enter != pexit:
                problems.append(f"agent {aid}: stay {k} enters at {enter}, not at {pexit}")
            if abs(px - x) + abs(py - y) > 1:
                problems.append(f"agent {aid}: jump from {(px, py)} to {(x, y)} at step {enter}")
    if tuple(path[0][:2]) != task[0]:
        problems.append(f"agent {aid}: starts at {tuple(path[0][:2])}, not at {task[0]}")
    if tuple(path[-1][:2]) != task[1]:
        problems.append(f"agent {aid}: ends at {tuple(path[-1][:2])}, not at {task[1]}")
    return problems


def check(rows: Sequence[str], tasks: Sequence[Task], doc: dict[str, Any]) -> list[str]:
    """Every problem of the output document ``doc`` for the instance ``(rows, tasks)``."""
    agents = doc.get("agents")
    if not isinstance(agents, list) or len(agents) != len(tasks):
        return [f"expected {len(tasks)} agents, got {len(agents or [])}"]
    problems: list[str] = []
    planned: dict[int, list[list[Any]]] = {}
    for i, agent in enumerate(agents):
        if agent.get("id") != i:
            problems.append(f"entry {i} has id {agent.get('id')!r}")
        if agent.get("planned") is True:
            found = _path_problems(rows, tasks[i], agent)
            problems += found
            if not found:
                planned[i] = agent["path"]
        elif agent.get("planned") is False:
            if agent.get("path") != []:
                problems.append(f"agent {i}: unplanned but has a path")
        else:
            problems.append(f"agent {i}: 'planned' is {agent.get('planned')!r}")
    if problems:
        return problems

    costs = {i: path[-1][2] for i, path in planned.items()}
    if doc.get("planned") != len(planned):
        problems.append(f"planned is {doc.get('planned')}, {len(planned)} agents have a path")
    if doc.get("sum_of_costs") != sum(costs.values()):
        problems.append(f"sum_of_costs is {doc.get('sum_of_costs')}, not {sum(costs.values())}")
    distances = [bfs_distance(rows, start, goal) for start, goal in tasks]
    bound = sum(d for d in distances if d is not None)
    if doc.get("lower_bound") != bound:
        problems.append(f"lower_bound is {doc.get('lower_bound')}, not {bound}")
    for i, c in costs.items():
        d = distances[i]
        if d is None or c < d:
            problems.append(f"agent {i}: cost {c} below its BFS distance {d}")

    horizon = max(costs.values(), default=0)
    where = {i: _positions(path, horizon) for i, path in planned.items()}
    for t in range(horizon + 1):
        at: dict[XY, int] = {}
        for i, cells in where.items():
            other = at.setdefault(cells[t], i)
            if other != i:
                problems.append(f"agents {other} and {i} both at {cells[t]} at step {t}")
        if t == horizon:
            break
        moves = {
            (cells[t], cells[t + 1]): i for i, cells in where.items() if cells[t] != cells[t + 1]
        }
        for (a, b), i in moves.items():
            j = moves.get((b, a))
            if j is not None and i < j:
                problems.append(f"agents {i} and {j} swap {a} and {b} at step {t}->{t + 1}")
    return problems
