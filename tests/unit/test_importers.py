"""Importers: node, lane and human-graph counts checked against the raw map text."""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path

import pytest

from services.common.importers import (
    cell_id,
    import_lorr,
    import_movingai,
    lorr_cell_id,
    read_grid,
)
from services.common.layout import LayoutError, NodeKind, layout_from_dict, layout_to_dict

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
MOVINGAI = DATA / "movingai_mapf"
LORR = DATA / "lorr_start_kit"

Cell = tuple[int, int]  # (col, row)


def data_file(*parts: str) -> Path:
    path = DATA.joinpath(*parts)
    if not path.is_file():
        pytest.skip(f"benchmark data not available: {path}")
    return path


def rows_of(path: Path) -> list[str]:
    lines = path.read_text().splitlines()
    height = int(lines[1].split()[1])
    return lines[4 : 4 + height]


def cells_where(rows: list[str], chars: str) -> set[Cell]:
    return {(c, r) for r, line in enumerate(rows) for c, ch in enumerate(line) if ch in chars}


def adjacent_pairs(cells: set[Cell]) -> int:
    return sum((c + 1, r) in cells for c, r in cells) + sum((c, r + 1) in cells for c, r in cells)


def flood(seeds: set[Cell], cells: set[Cell]) -> set[Cell]:
    reached = set(seeds)
    todo = deque(seeds)
    while todo:
        c, r = todo.popleft()
        for nb in ((c + 1, r), (c - 1, r), (c, r + 1), (c, r - 1)):
            if nb in cells and nb not in reached:
                reached.add(nb)
                todo.append(nb)
    return reached


def largest_component(cells: set[Cell]) -> set[Cell]:
    best: set[Cell] = set()
    left = set(cells)
    while left:
        comp = flood({min(left)}, left)
        left -= comp
        if len(comp) > len(best):
            best = comp
    return best


def cell_of(node_id: str) -> Cell:
    col, row = node_id[1:].split("_r")
    return int(col), int(row)


# --------------------------------------------------------------------------- MovingAI


MOVINGAI_MAPS = {
    "warehouse-10-20-10-2-1": 5699,
    "warehouse-10-20-10-2-2": 9776,
}


@pytest.mark.parametrize(("name", "free_cells"), MOVINGAI_MAPS.items())
def test_movingai_counts_match_raw_map(name: str, free_cells: int) -> None:
    path = data_file("movingai_mapf", name, f"{name}.map")
    rows = rows_of(path)
    height, width = len(rows), len(rows[0])
    free = cells_where(rows, ".")
    obstacle = cells_where(rows, "@T")
    assert len(free) == free_cells  # the figure quoted in the data README
    border = {(c, r) for c, r in obstacle if c in (0, width - 1) or r in (0, height - 1)}
    shelf = obstacle - flood(border, obstacle)
    nodes = free | shelf
    assert largest_component(nodes) == nodes  # these maps are one component

    layout = import_movingai(path)
    assert len(layout.nodes) == len(nodes)
    assert len(layout.lanes) == adjacent_pairs(nodes)
    storage = [n for n in layout.nodes.values() if n.kind == NodeKind.STORAGE]
    assert {cell_of(n.id) for n in storage} == shelf
    assert len(layout.racks) == len(shelf)
    reserved = {cell_of(s.node) for s in layout.stations.values()}
    reserved |= {cell_of(q) for s in layout.stations.values() for q in s.queue}
    reserved |= {cell_of(c) for c in layout.chargers}
    assert len(layout.stations) == 4 and len(layout.chargers) == 50
    assert all(len(s.queue) == 4 for s in layout.stations.values())
    human = free - reserved
    assert {cell_of(n) for n in layout.human_nodes} == human
    assert len(layout.human_edges) == adjacent_pairs(human)
    for c, r in list(nodes)[::97]:
        node = layout.nodes[cell_id(c, r)]
        assert (node.x, node.y) == (c, height - 1 - r)

    shelf_cols = sorted({c for c, _ in shelf})
    assert all(cell_of(s.node)[0] < shelf_cols[0] for s in layout.stations.values())
    assert all(cell_of(c)[0] > shelf_cols[-1] for c in layout.chargers)
    cols, rows_ = [c for c, _ in free], [r for _, r in free]
    corners = {(min(cols), max(rows_)), (max(cols), max(rows_)), (min(cols), min(rows_))}
    corners.add((max(cols), min(rows_)))
    assert {cell_of(g) for g in layout.human_goals} == corners
    entry = layout.entries[0]
    assert layout.nodes[entry].kind == NodeKind.ENTRY and cell_of(entry)[1] == max(rows_)


def test_movingai_rack_every() -> None:
    name = "warehouse-10-20-10-2-1"
    path = data_file("movingai_mapf", name, f"{name}.map")
    full = import_movingai(path)
    sparse = import_movingai(path, rack_every=3)
    shelves = sum(n.kind == NodeKind.STORAGE for n in full.nodes.values())
    assert len(sparse.racks) == math.ceil(shelves / 3)
    assert len(sparse.nodes) == len(full.nodes)
    with pytest.raises(ValueError, match="rack_every"):
        import_movingai(path, rack_every=0)


def test_movingai_large_map_imports() -> None:
    # (how long it takes is a benchmark's business, not a test's: these machines are shared)
    name = "warehouse-20-40-10-2-2"
    path = data_file("movingai_mapf", name, f"{name}.map")
    layout = import_movingai(path)
    assert len(layout.nodes) == 340 * 164 - 1004  # minus the border wall (see the data notes)
    assert sum(n.kind != NodeKind.STORAGE for n in layout.nodes.values()) == 38756


# --------------------------------------------------------------------------- LoRR


@pytest.mark.parametrize(
    "parts",
    [
        ("lorr_start_kit", "2023_format", "maps", "warehouse_small.map"),
        ("lorr_start_kit", "2024_format", "maps", "warehouse_large.map"),
    ],
    ids=["warehouse_small", "warehouse_large_2024"],
)
def test_lorr_counts_match_raw_map(parts: tuple[str, ...]) -> None:
    path = data_file(*parts)
    rows = rows_of(path)
    width = len(rows[0])
    traversable = cells_where(rows, ".ES")
    kept = largest_component(traversable)
    human = largest_component(cells_where(rows, ".") & kept)

    layout = import_lorr(path)
    assert len(layout.nodes) == len(kept)
    assert len(layout.lanes) == adjacent_pairs(kept)
    assert len(layout.stations) == len(cells_where(rows, "E") & kept)
    assert all(s.queue == () for s in layout.stations.values())
    assert len(layout.racks) == len(cells_where(rows, "S") & kept)
    assert layout.chargers == ()
    assert {cell_of(n) for n in layout.human_nodes} == human
    assert len(layout.human_edges) == adjacent_pairs(human)
    obstacle = cells_where(rows, "@T")
    assert not any(cell_of(n) in obstacle for n in layout.nodes)
    first_e = next(
        r * width + c for r, line in enumerate(rows) for c, ch in enumerate(line) if ch == "E"
    )
    assert layout.nodes[lorr_cell_id(first_e, width)].kind == NodeKind.STATION


def test_lorr_small_round_trips() -> None:
    layout = import_lorr(data_file("lorr_start_kit", "2023_format", "maps", "warehouse_small.map"))
    assert len(layout.nodes) == 895 + 40 + 342  # '.', 'E' and 'S' cells of the 57 x 33 map
    assert layout_from_dict(layout_to_dict(layout)) == layout


# --------------------------------------------------------------------------- synthetic maps


SMALL = """\
@@@@@@@@@@@@@@@@
@..............@
@......@@......@
@..............@
@......@@......@
@..............@
@@@@@@@@@@@@@@@@
@...@@@@@@@@@@@@
@@@@@@@@@@@@@@@@
"""


def write_map(tmp_path: Path, body: str, name: str = "m.map") -> Path:
    rows = body.splitlines()
    path = tmp_path / name
    path.write_text(f"type octile\nheight {len(rows)}\nwidth {len(rows[0])}\nmap\n{body}")
    return path


def test_synthetic_movingai(tmp_path: Path) -> None:
    layout = import_movingai(write_map(tmp_path, SMALL), stations=2, chargers=3)
    assert layout.name == "m"
    free = cells_where(SMALL.splitlines(), ".")
    assert len(layout.nodes) == len(free) - 3 + 4  # the 3-cell pocket is dropped; 4 shelves
    stations = sorted(layout.stations.values(), key=lambda s: s.id)
    assert [cell_of(s.node) for s in stations] == [(1, 2), (1, 4)]
    assert stations[0].queue == tuple(cell_id(c, 2) for c in (5, 4, 3, 2))
    assert [cell_of(c) for c in layout.chargers] == [(14, 2), (14, 3), (14, 4)]
    assert set(layout.racks.keys()) == {"R1", "R2", "R3", "R4"}
    assert layout.entries == (cell_id(7, 5),)
    assert {cell_of(g) for g in layout.human_goals} == {(1, 5), (14, 5), (1, 1), (14, 1)}


def test_narrow_open_area_shortens_queues(tmp_path: Path) -> None:
    body = "@@@@@@@@\n@......@\n@...@..@\n@......@\n@...@..@\n@......@\n@@@@@@@@\n"
    layout = import_movingai(write_map(tmp_path, body), stations=1, chargers=2)
    (station,) = layout.stations.values()
    assert len(station.queue) == 1  # columns 1..3 hold the station, one queue node, access


def test_no_room_for_stations(tmp_path: Path) -> None:
    body = "@@@@@\n@.@.@\n@@@@@\n"
    with pytest.raises(LayoutError, match=r"m\.map: no room for a picking station"):
        import_movingai(write_map(tmp_path, body))


def test_synthetic_lorr(tmp_path: Path) -> None:
    body = "@@@@@@\n.E..S.\n..@@S.\n......\n"
    layout = import_lorr(write_map(tmp_path, body))
    assert len(layout.nodes) == body.count(".") + 3
    assert [s.node for s in layout.stations.values()] == [cell_id(1, 1)]
    assert [r.node for r in layout.racks.values()] == [cell_id(4, 1), cell_id(4, 2)]
    assert len(layout.human_goals) == 4


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("typo octile\nheight 1\nwidth 1\nmap\n.\n", r"m\.map:1: expected 'type'"),
        ("type octile\nheight x\nwidth 1\nmap\n.\n", r"m\.map:2: height and width must be"),
        ("type octile\nheight 3\nwidth 2\nmap\n..\n", r"m\.map: expected 3 map rows"),
        ("type octile\nheight 2\nwidth 3\nmap\n...\n..\n", r"m\.map:6: map row has 2 cells"),
        ("type octile\nheight 1\nwidth 3\nmap\n.x.\n", r"m\.map:5: unknown map character 'x'"),
    ],
)
def test_bad_map_files(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "m.map"
    path.write_text(text)
    with pytest.raises(LayoutError, match=message):
        import_movingai(path)


def test_read_grid_and_missing_file(tmp_path: Path) -> None:
    grid = read_grid(write_map(tmp_path, "..@\n@..\n"))
    assert grid.shape == (2, 3) and grid[0, 2] == "@"
    with pytest.raises(LayoutError, match="cannot read map file"):
        read_grid(tmp_path / "missing.map")
    with pytest.raises(LayoutError, match=r"bad\.map:5: unknown map character 'X'"):
        import_lorr(write_map(tmp_path, ".X.\n", "bad.map"))
