"""One-shot MAPF (prioritised SIPP): hand-made maps, SIPP against brute force, real scens, CLI."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.cli import main
from services.fleet.mapf import (
    ORDERS,
    Grid,
    MapfError,
    PlanResult,
    Reservations,
    Task,
    Visit,
    plan,
    read_scen,
    sipp,
)
from services.fleet.mapf_cli import ORDER_CHOICES
from tests.unit.fleet.mapf_check import Task as CheckTask
from tests.unit.fleet.mapf_check import check, read_map, read_tasks

DATA = Path("/work/shared/data/movingai_mapf/warehouse-10-20-10-2-1")
WAREHOUSE_MAP = DATA / "warehouse-10-20-10-2-1.map"
WAREHOUSE_SCEN = DATA / "warehouse-10-20-10-2-1-random-1.scen"


def _solve(rows: list[str], tasks: list[Task], **kwargs: Any) -> tuple[PlanResult, dict]:
    """Plan ``tasks`` on ``rows``, check the output independently, return both."""
    result = plan(Grid.from_rows(rows), tasks, **kwargs)
    doc = result.to_json()
    assert check(rows, [(t.start, t.goal) for t in tasks], doc) == []
    return result, doc


def _cells(doc: dict, agent: int) -> list[tuple[int, int]]:
    """The cells an agent's output path visits, in order."""
    return [(x, y) for x, y, _, _ in doc["agents"][agent]["path"]]


# hand-made maps ----------------------------------------------------------------------------
def test_corridor_swap_uses_the_pocket() -> None:
    rows = [".......", "@@@@@.@"]  # a 1-wide corridor with one pocket below x = 5
    tasks = [Task((0, 0), (6, 0)), Task((6, 0), (0, 0))]
    result, doc = _solve(rows, tasks, restarts=False)
    assert result.planned == 2
    assert (5, 1) in _cells(doc, 1)  # agent 1 steps aside while agent 0 passes
    assert [result.paths[0][-1][1], result.paths[1][-1][1]] == [6, 11]
    assert doc["sum_of_costs"] == 17 and doc["lower_bound"] == 12


def test_goal_on_another_agents_route_is_reached_after_it_passes() -> None:
    rows = ["......", "@@@@.@"]
    tasks = [Task((0, 0), (5, 0)), Task((4, 1), (3, 0))]  # agent 1's goal lies on 0's route
    result, doc = _solve(rows, tasks, order="scen", restarts=False)
    # agent 0 passes (3, 0) at 3 and (4, 0) at 4; agent 1 follows it in and parks at 6
    assert doc["agents"][1]["path"] == [[4, 1, 0, 5], [4, 0, 5, 6], [3, 0, 6, None]]
    assert result.sum_of_costs == 5 + 6


def test_goal_deep_in_a_dead_end_must_be_reached_last() -> None:
    rows = ["@@@@...", "......."]  # dead end (0..3, 1) leading to a room
    tasks = [Task((5, 0), (1, 1)), Task((6, 0), (0, 1))]  # agent 0 would wall agent 1 out
    first, doc = _solve(rows, tasks, restarts=False)
    assert first.planned == 1 and doc["agents"][1] == {"id": 1, "planned": False, "path": []}
    result, doc = _solve(rows, tasks)
    assert result.planned == 2 and result.passes == 2 and result.priorities == [1, 0]
    # agent 0 follows agent 1 in and parks once agent 1 has passed its goal (1, 1)
    assert [result.paths[0][-1][1], result.paths[1][-1][1]] == [7, 7]
    assert doc["lower_bound"] == 5 + 7


def test_unplannable_agent_blocks_nobody() -> None:
    rows = ["...."]  # agent 1 starts on agent 0's goal at a dead end; nobody can pass
    tasks = [Task((2, 0), (0, 0)), Task((0, 0), (3, 0)), Task((3, 0), (3, 0))]
    _, doc = _solve(rows, tasks, restarts=False)
    # agent 2 may keep agent 1's goal: agent 1 has no plan, so it reserves nothing
    assert [a["planned"] for a in doc["agents"]] == [True, False, True]
    assert _cells(doc, 0) == [(2, 0), (1, 0), (0, 0)]  # through agent 1's start
    assert doc["planned"] == 2 and doc["sum_of_costs"] == 2 and doc["lower_bound"] == 5


def test_start_on_goal_costs_nothing_and_duplicate_goal_fails() -> None:
    rows = ["..."]
    result, doc = _solve(rows, [Task((1, 0), (1, 0)), Task((0, 0), (1, 0))])
    assert doc["agents"][0]["path"] == [[1, 0, 0, None]]
    assert result.planned == 1 and result.sum_of_costs == 0


def test_time_limit_reports_the_rest_unplanned() -> None:
    rows = ["." * 30] * 30
    tasks = [Task((i, 0), (29 - i, 29)) for i in range(30)]
    result, _doc = _solve(rows, tasks, time_limit_s=1e-9)
    assert result.timed_out and result.planned < 30


def test_orders() -> None:
    assert set(ORDER_CHOICES) == set(ORDERS)
    rows = ["........"]
    tasks = [Task((0, 0), (1, 0)), Task((7, 0), (3, 0))]
    for order in ORDERS:
        result, _ = _solve(rows, tasks, order=order)
        assert result.planned == 2
    assert plan(Grid.from_rows(rows), tasks, order="longest").priorities == [1, 0]
    with pytest.raises(ValueError, match="unknown order"):
        plan(Grid.from_rows(rows), tasks, order="random")


# SIPP against a brute-force BFS over (cell, t) ----------------------------------------------
def _walk(draw: st.DrawFn, free: list[tuple[int, int]]) -> list[tuple[tuple[int, int], int]]:
    """A random walk of another agent: ``(cell, t)`` for t = 0, 1, ..."""
    cell = draw(st.sampled_from(free))
    walk = [(cell, 0)]
    for t in range(1, draw(st.integers(0, 12)) + 1):
        x, y = cell
        options = [c for c in ((x, y), (x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)) if c in free]
        cell = draw(st.sampled_from(options))
        walk.append((cell, t))
    return walk


@st.composite
def instances(draw: st.DrawFn) -> tuple[list[str], list, bool, tuple, tuple]:
    """A small grid, up to 3 random walks (held forever or not), a start and a goal."""
    width, height = draw(st.integers(2, 6)), draw(st.integers(1, 5))
    cells = draw(st.lists(st.booleans(), min_size=width * height, max_size=width * height))
    rows = [
        "".join("." if cells[y * width + x] or x == y == 0 else "@" for x in range(width))
        for y in range(height)
    ]
    free = [(x, y) for y in range(height) for x in range(width) if rows[y][x] == "."]
    walks = [_walk(draw, free) for _ in range(draw(st.integers(0, 3)))]
    forever = draw(st.booleans())
    return rows, walks, forever, draw(st.sampled_from(free)), draw(st.sampled_from(free))


def _brute_force(
    rows: list[str], walks: list, forever: bool, start: tuple, goal: tuple
) -> int | None:
    """The least t at which an agent can be on ``goal`` and stay, by BFS over (cell, t)."""
    last = max((t for walk in walks for _, t in walk), default=0)
    free = {(x, y) for y, row in enumerate(rows) for x, ch in enumerate(row) if ch == "."}

    def busy(cell: tuple, t: int) -> bool:
        for walk in walks:
            if t < len(walk) and walk[t][0] == cell:
                return True
            if t >= len(walk) and forever and walk[-1][0] == cell:
                return True
        return False

    def swapped(a: tuple, b: tuple, t: int) -> bool:  # someone goes b -> a from t to t + 1
        return any(t + 1 < len(w) and w[t][0] == b and w[t + 1][0] == a for w in walks)

    horizon = last + len(free) + 2
    layer = {start} if not busy(start, 0) else set()
    for t in range(horizon + 1):
        if goal in layer and not any(busy(goal, u) for u in range(t, horizon + 1)):
            return t
        nxt = set()
        for x, y in layer:
            for c in ((x, y), (x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
                if c in free and not busy(c, t + 1) and not swapped((x, y), c, t):
                    nxt.add(c)
        layer = nxt
    return None


def _reserve_walk(grid: Grid, res: Reservations, k: int, walk: list, forever: bool) -> None:
    """Reserve a walk as a plan (its last cell held forever, or only for its last step)."""
    visits: list[Visit] = []
    for cell, t in walk:
        c = grid.index[cell]
        if visits and visits[-1][0] == c:
            continue
        if visits:
            visits[-1] = (visits[-1][0], visits[-1][1], t)
        visits.append((c, t, None))
    if not forever:
        visits[-1] = (visits[-1][0], visits[-1][1], len(walk))
    res.reserve(f"walk:{k}", visits)


@settings(max_examples=300, deadline=None)
@given(instances())
def test_single_agent_sipp_matches_space_time_bfs(case: tuple) -> None:
    rows, walks, forever, start, goal = case
    grid = Grid.from_rows(rows)
    res = Reservations(grid)
    for k, walk in enumerate(walks):
        for c in range(len(grid)):  # cache every cell's intervals, so reserving splits them
            res.windows(c)
        _reserve_walk(grid, res, k, walk, forever)
    fresh = Reservations(grid)  # the same timelines, intervals read afresh
    fresh.timelines = res.timelines
    assert [res.windows(c) for c in range(len(grid))] == [
        fresh.windows(c) for c in range(len(grid))
    ]
    target = grid.index[goal]
    heuristic = grid.distances([target])[0].tolist()
    path, _ = sipp(grid, res, grid.index[start], target, heuristic)
    expected = _brute_force(rows, walks, forever, start, goal)
    assert (None if path is None else path[-1][1]) == expected
    if path is None:
        return
    # the plan itself obeys the walks: expand it and compare step by step
    cells = [grid.cells[c] for c, enter, exit_ in path for _ in range(enter, exit_ or enter + 1)]
    assert cells[0] == start and cells[-1] == goal
    horizon = max((t for walk in walks for _, t in walk), default=0) + len(cells) + 2
    cells += [goal] * (horizon - len(cells) + 1)
    for walk in walks:
        theirs = [c for c, _ in walk]
        theirs += [theirs[-1] if forever else None] * (horizon - len(theirs) + 1)
        for t in range(horizon):
            assert cells[t] != theirs[t]
            assert (cells[t], cells[t + 1]) != (theirs[t + 1], theirs[t]) or cells[t] == cells[
                t + 1
            ]


# real scens --------------------------------------------------------------------------------
needs_data = pytest.mark.skipif(not WAREHOUSE_SCEN.exists(), reason="MovingAI data missing")


@needs_data
def test_warehouse_first_50_agents_are_valid() -> None:
    grid = Grid.from_file(WAREHOUSE_MAP)
    tasks = read_scen(WAREHOUSE_SCEN, 50, grid)
    assert [(t.start, t.goal) for t in tasks] == read_tasks(WAREHOUSE_SCEN, 50)
    result = plan(grid, tasks)
    doc = result.to_json()
    assert check(read_map(WAREHOUSE_MAP), read_tasks(WAREHOUSE_SCEN, 50), doc) == []
    assert result.planned == 50
    assert result.lower_bound <= result.sum_of_costs <= 1.2 * result.lower_bound


@needs_data
def test_checker_catches_a_jump_and_a_wrong_sum() -> None:
    rows = read_map(WAREHOUSE_MAP)
    tasks: list[CheckTask] = read_tasks(WAREHOUSE_SCEN, 5)
    doc = plan(Grid.from_rows(rows), [Task(*t) for t in tasks]).to_json()
    assert check(rows, tasks, doc) == []
    broken = json.loads(json.dumps(doc))
    broken["agents"][1]["path"][1][0] += 2
    assert any("jump" in p for p in check(rows, tasks, broken))
    broken = json.loads(json.dumps(doc))
    broken["sum_of_costs"] += 1
    assert any("sum_of_costs" in p for p in check(rows, tasks, broken))


def test_checker_catches_vertex_swap_and_goal_conflicts() -> None:
    rows = ["...."]
    tasks: list[CheckTask] = [((0, 0), (3, 0)), ((3, 0), (0, 0))]

    def doc(a: list, b: list) -> dict:
        paths = [a, b]
        return {
            "agents": [{"id": i, "planned": True, "path": p} for i, p in enumerate(paths)],
            "planned": 2,
            "sum_of_costs": sum(p[-1][2] for p in paths),
            "lower_bound": 6,
        }

    walk = [[0, 0, 0, 1], [1, 0, 1, 2], [2, 0, 2, 3], [3, 0, 3, None]]
    back = [[3, 0, 0, 1], [2, 0, 1, 2], [1, 0, 2, 3], [0, 0, 3, None]]
    problems = check(rows, tasks, doc(walk, back))
    assert any("swap" in p for p in problems)
    vertex = [[3, 0, 0, 1], [2, 0, 1, 3], [1, 0, 3, 4], [0, 0, 4, None]]
    assert any("both at" in p for p in check(rows, tasks, doc(walk, vertex)))
    one = [{"id": 0, "planned": True, "path": walk}, {"id": 1, "planned": False, "path": []}]
    fine = {"agents": one, "planned": 1, "sum_of_costs": 3, "lower_bound": 6}
    assert check(rows, tasks, fine) == []
    # goals block forever: agent 1 passes agent 0's goal after agent 0 parked there
    rows = ["....", "...."]
    tasks = [((0, 0), (1, 0)), ((0, 1), (3, 0))]
    parked = [[0, 0, 0, 1], [1, 0, 1, None]]
    late = [[0, 1, 0, 2], [0, 0, 2, 3], [1, 0, 3, 4], [2, 0, 4, 5], [3, 0, 5, None]]
    bad = {
        "agents": [
            {"id": 0, "planned": True, "path": parked},
            {"id": 1, "planned": True, "path": late},
        ],
        "planned": 2,
        "sum_of_costs": 6,
        "lower_bound": 5,
    }
    assert any("both at (1, 0)" in p for p in check(rows, tasks, bad))


# scen parsing and the CLI ------------------------------------------------------------------
def _write_instance(folder: Path, rows: list[str], tasks: list[Task]) -> tuple[Path, Path]:
    map_path, scen_path = folder / "tiny.map", folder / "tiny.scen"
    header = f"type octile\nheight {len(rows)}\nwidth {len(rows[0])}\nmap\n"
    map_path.write_text(header + "\n".join(rows) + "\n")
    lines = [
        f"0\ttiny.map\t{len(rows[0])}\t{len(rows)}\t{t.start[0]}\t{t.start[1]}\t"
        f"{t.goal[0]}\t{t.goal[1]}\t1.0"
        for t in tasks
    ]
    scen_path.write_text("version 1\n" + "\n".join(lines) + "\n")
    return map_path, scen_path


def test_read_scen_errors(tmp_path: Path) -> None:
    rows = ["...", ".@."]
    map_path, scen_path = _write_instance(tmp_path, rows, [Task((0, 0), (2, 1))])
    grid = Grid.from_file(map_path)
    assert read_scen(scen_path, 1, grid) == [Task((0, 0), (2, 1))]
    with pytest.raises(MapfError, match="asked for 2 agents"):
        read_scen(scen_path, 2, grid)
    _write_instance(tmp_path, rows, [Task((1, 1), (2, 1))])
    with pytest.raises(MapfError, match=r"start \(1, 1\) is not a free cell"):
        read_scen(scen_path, 1, grid)
    scen_path.write_text("version 2\n")
    with pytest.raises(MapfError, match="version 1"):
        read_scen(scen_path, 0)
    scen_path.write_text("version 1\n0\ttiny.map\t3\t2\t0\t0\n")
    with pytest.raises(MapfError, match="9 tab-separated"):
        read_scen(scen_path, 1)
    scen_path.write_text("version 1\n0\ttiny.map\t4\t2\t0\t0\t1\t0\t1.0\n")
    with pytest.raises(MapfError, match="4x2 map"):
        read_scen(scen_path, 1, grid)


def test_cli_plan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = [".......", "@@@@@.@"]
    tasks = [Task((0, 0), (6, 0)), Task((6, 0), (0, 0))]
    map_path, scen_path = _write_instance(tmp_path, rows, tasks)
    out = tmp_path / "plans.json"
    argv = ["plan", "--map", str(map_path), "--scen", str(scen_path), "--agents", "2"]
    assert main([*argv, "--out", str(out), "--time-limit", "5"]) == 0
    assert "planned 2/2 agents" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert check(read_map(map_path), read_tasks(scen_path, 2), doc) == []
    assert doc["planned"] == 2 and doc["sum_of_costs"] == 17 and doc["lower_bound"] == 12
    assert main([*argv[:-1], "3", "--out", str(out)]) == 2
    assert "asked for 3 agents" in capsys.readouterr().err
    assert main([*argv, "--out", str(out), "--time-limit", "0"]) == 2
