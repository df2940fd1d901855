"""Build layouts from public warehouse benchmark maps.

Both importers read the MovingAI text grid (``type octile`` / ``height H`` / ``width W`` /
``map`` then H rows of W characters) and produce a validated :class:`Layout` on a 1 m grid:

* cell (col, row) becomes node ``c{col}_r{row}`` (see :func:`cell_id`) at x = col,
  y = H - 1 - row, so north is up and the map's top-left cell is at (0, H - 1);
* robot lanes join every pair of 4-adjacent node cells (no restriction for queues, stations
  or chargers; the planner decides what to drive through);
* only the largest 4-connected component of node cells is kept (ties: the component of the
  first cell in row-major order); the human graph is the largest 4-connected component of the
  human walkable cells inside it, minus station, queue and charger cells;
* the human entry is the human walkable cell nearest to the middle of the bottom edge of the
  human graph's bounding box (relabelled to kind ``entry``), and the four human goals are the
  human cells nearest to that box's corners (SW, SE, NW, NE), never the entry;
* racks get 3–6 SKUs each from :func:`~services.common.layout.random_skus` (``seed``).

:func:`import_movingai` (MovingAI MAPF warehouse maps, Kiva reading): obstacle cells are
shelves, i.e. storage nodes with racks that unloaded robots drive under, except obstacle
components touching the map border, which are walls (no nodes). Humans walk on free cells.
Stations with straight queues go into the open area left of the shelves, chargers into a
column at the right end.

:func:`import_lorr` (League of Robot Runners, obstacles are walls): ``.`` free road, ``E``
emitter = picking station with an empty queue, ``S`` service point = storage node with a
rack, ``@``/``T`` obstacle (no node). No chargers. Humans walk on ``.`` cells only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import ndimage

from services.common.layout import (
    DEFAULT_PICK_TIME_S,
    Lane,
    Layout,
    LayoutError,
    Node,
    NodeKind,
    Rack,
    Station,
    random_skus,
    validate,
)

MOVINGAI_FREE = ".GS"
"""MovingAI characters read as free floor (``S`` is swamp, passable, in MovingAI maps)."""
MOVINGAI_OBSTACLE = "@OTW"
"""MovingAI characters read as obstacles (shelves, or walls when they touch the border)."""
LORR_CHARS = {".": NodeKind.ROAD, "E": NodeKind.STATION, "S": NodeKind.STORAGE}
"""LoRR characters that are traversable cells, and the node kind each becomes."""
LORR_OBSTACLE = "@T"
"""LoRR obstacle characters (no node)."""


def cell_id(col: int, row: int) -> str:
    """Node id of map cell (col, row) in imported layouts; row 0 is the map's top row."""
    return f"c{col}_r{row}"


def lorr_cell_id(loc: int, width: int) -> str:
    """Node id of the LoRR linear location ``loc = row * width + col``."""
    return cell_id(loc % width, loc // width)


def read_grid(path: str | Path) -> np.ndarray:
    """The character grid of a MovingAI-style map file as an ``(H, W)`` array of ``'U1'``.

    Raises :class:`LayoutError` naming the file and line for a bad header or row.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="ascii").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise LayoutError(f"{path}: cannot read map file: {exc}") from exc
    header: dict[str, str] = {}
    for lineno, line in enumerate(lines[:4], start=1):
        key, _, value = line.strip().partition(" ")
        expected = ("type", "height", "width", "map")[lineno - 1]
        if key != expected:
            raise LayoutError(f"{path}:{lineno}: expected {expected!r} header line, got {line!r}")
        header[key] = value.strip()
    try:
        height, width = int(header["height"]), int(header["width"])
    except ValueError as exc:
        raise LayoutError(f"{path}:2: height and width must be integers ({exc})") from exc
    if height <= 0 or width <= 0 or len(lines) < 4 + height:
        raise LayoutError(f"{path}: expected {height} map rows after the header")
    rows = lines[4 : 4 + height]
    for i, row in enumerate(rows):
        if len(row) != width:
            raise LayoutError(f"{path}:{5 + i}: map row has {len(row)} cells, expected {width}")
    return np.array([list(row) for row in rows], dtype="U1")


def import_movingai(
    path: str | Path,
    *,
    rack_every: int = 1,
    stations: int = 4,
    queue_length: int = 4,
    chargers: int = 50,
    seed: int = 7,
) -> Layout:
    """Import a MovingAI ``.map`` with the Kiva reading (see the module docstring).

    ``rack_every``: every k-th shelf cell (row-major) holds a rack, the others are empty
    storage nodes. ``stations``: picking stations in the open area left of the shelves, at
    x = the leftmost free column, each with ``queue_length`` queue nodes east of it in the same
    row (fewer if the area is narrower), rows spread evenly with at least one free row between
    stations. ``chargers``: charger cells in the rightmost free column right of the shelves,
    a centred contiguous run, continuing two columns further left when the column is full.
    Raises :class:`LayoutError` when the map has no room for a single station.
    """
    if rack_every < 1:
        raise ValueError(f"rack_every must be >= 1, got {rack_every}")
    path = Path(path)
    grid = read_grid(path)
    free = np.isin(grid, list(MOVINGAI_FREE))
    obstacle = np.isin(grid, list(MOVINGAI_OBSTACLE))
    _check_chars(path, grid, free | obstacle, MOVINGAI_FREE + MOVINGAI_OBSTACLE)
    labels, _ = ndimage.label(obstacle)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    shelf = obstacle & ~np.isin(labels, border[border > 0])
    cells = _largest_component(free | shelf)
    shelf &= cells
    human = _largest_component(free & cells)
    kinds = np.full(grid.shape, "", dtype="U7")
    kinds[cells] = NodeKind.ROAD.value
    kinds[shelf] = NodeKind.STORAGE.value

    shelf_cols = np.flatnonzero(shelf.any(axis=0))
    free_cols = np.flatnonzero(human.any(axis=0))
    if len(free_cols) == 0:
        raise LayoutError(f"{path}: the map has no free cells")
    if len(shelf_cols):
        left_end, right_start = shelf_cols[0], shelf_cols[-1] + 1
    else:
        left_end = right_start = (free_cols[0] + free_cols[-1] + 1) // 2
    station_list = _place_stations(
        path, human, kinds, free_cols[0], left_end, stations, queue_length
    )
    charger_cells = _place_chargers(human, kinds, right_start, free_cols[-1], chargers)
    human &= kinds == NodeKind.ROAD.value
    shelf_cells = np.argwhere(shelf)  # row-major
    rack_cells = [tuple(rc) for rc in shelf_cells[::rack_every].tolist()]
    name = path.stem
    return _build(name, grid.shape, kinds, human, rack_cells, station_list, charger_cells, seed)


def import_lorr(path: str | Path, *, seed: int = 7) -> Layout:
    """Import a League of Robot Runners map (obstacles are walls; see the module docstring).

    Every ``E`` cell becomes station ``P<k>`` (row-major order) with an empty queue, every ``S``
    cell a storage node holding rack ``R<k>``; no chargers are placed.
    """
    path = Path(path)
    grid = read_grid(path)
    traversable = np.isin(grid, list(LORR_CHARS))
    _check_chars(
        path,
        grid,
        traversable | np.isin(grid, list(LORR_OBSTACLE)),
        "".join(LORR_CHARS) + LORR_OBSTACLE,
    )
    cells = _largest_component(traversable)
    kinds = np.full(grid.shape, "", dtype="U7")
    for char, kind in LORR_CHARS.items():
        kinds[cells & (grid == char)] = kind.value
    human = _largest_component(cells & (grid == "."))
    station_list = [((r, c), ()) for r, c in np.argwhere(kinds == NodeKind.STATION.value).tolist()]
    rack_cells = [tuple(rc) for rc in np.argwhere(kinds == NodeKind.STORAGE.value).tolist()]
    return _build(path.stem, grid.shape, kinds, human, rack_cells, station_list, [], seed)


def _check_chars(path: Path, grid: np.ndarray, known: np.ndarray, allowed: str) -> None:
    if not known.all():
        row, col = np.argwhere(~known)[0].tolist()
        raise LayoutError(
            f"{path}:{5 + row}: unknown map character {str(grid[row, col])!r} in column {col + 1}; "
            f"expected one of {allowed!r}"
        )


def _largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 4-connected component of ``mask`` (first in row-major order on ties)."""
    labels, count = ndimage.label(mask)
    if count == 0:
        return mask.copy()
    sizes = np.bincount(labels.ravel())[1:]
    return labels == int(np.argmax(sizes)) + 1


def _place_stations(
    path: Path,
    human: np.ndarray,
    kinds: np.ndarray,
    first_col: int,
    left_end: int,
    count: int,
    queue_length: int,
) -> list[tuple[tuple[int, int], tuple[tuple[int, int], ...]]]:
    """Put ``count`` stations with straight queues between ``first_col`` and ``left_end``.

    A station at (row, col0) needs free human cells in rows row-1..row+1 over columns
    col0..col0+q+1 (station, q queue cells, one access cell east of the queue entry).
    Marks the cells in ``kinds`` and returns ``[((row, col), queue cells), ...]``.
    """
    q = max(0, min(queue_length, left_end - first_col - 2))
    cols = slice(first_col, first_col + q + 2)
    band = human[:, cols].all(axis=1)
    candidates = [r for r in range(1, len(band) - 1) if band[r - 1 : r + 2].all()]
    chosen: list[int] = []
    for i in range(count):
        if not candidates:
            break
        row = candidates[min(len(candidates) - 1, int((i + 0.5) * len(candidates) / count))]
        if all(abs(row - c) >= 2 for c in chosen):
            chosen.append(row)
    if not chosen:
        raise LayoutError(f"{path}: no room for a picking station left of the shelves")
    placed = []
    for row in sorted(chosen):
        kinds[row, first_col] = NodeKind.STATION.value
        queue = tuple((row, first_col + q - i) for i in range(q))  # from the entry westwards
        for cell in queue:
            kinds[cell] = NodeKind.QUEUE.value
        placed.append(((row, first_col), queue))
    return placed


def _place_chargers(
    human: np.ndarray, kinds: np.ndarray, right_start: int, last_col: int, count: int
) -> list[tuple[int, int]]:
    """Mark up to ``count`` charger cells in columns last_col, last_col-2, ... >= right_start.

    Every column but the last keeps its first and last free cell free, so that the walkable
    column between two charger columns stays connected to the rest of the floor.
    """
    placed: list[tuple[int, int]] = []
    col = last_col
    while len(placed) < count and col >= right_start:
        rows = np.flatnonzero(human[:, col] & (kinds[:, col] == NodeKind.ROAD.value))
        if col != last_col:
            rows = rows[1:-1]
        take = min(count - len(placed), len(rows))
        start = (len(rows) - take) // 2
        for row in rows[start : start + take].tolist():
            kinds[row, col] = NodeKind.CHARGER.value
            placed.append((row, col))
        col -= 2
    return sorted(placed)


def _build(
    name: str,
    shape: tuple[int, int],
    kinds: np.ndarray,
    human: np.ndarray,
    rack_cells: list[tuple[int, int]],
    station_list: list[tuple[tuple[int, int], tuple[tuple[int, int], ...]]],
    charger_cells: list[tuple[int, int]],
    seed: int,
) -> Layout:
    """Assemble and validate the layout from the cell kinds and the human mask."""
    height = shape[0]
    present = kinds != ""
    human_cells = np.argwhere(human)
    if len(human_cells) == 0:
        raise LayoutError(f"{name}: no cell is human walkable")
    entry = _nearest(
        human_cells,
        ((human_cells[:, 1].min() + human_cells[:, 1].max()) / 2, human_cells[:, 0].max()),
    )
    kinds[entry] = NodeKind.ENTRY.value
    goals = _corner_goals(human_cells, entry)

    rows, cols = np.nonzero(present)
    ids = {(r, c): cell_id(c, r) for r, c in zip(rows.tolist(), cols.tolist(), strict=True)}
    nodes = {
        nid: Node(nid, float(c), float(height - 1 - r), NodeKind(kinds[r, c]))
        for (r, c), nid in ids.items()
    }
    lanes = tuple(Lane(ids[a], ids[b]) for a, b in _adjacent_pairs(present))
    human_edges = tuple((ids[a], ids[b]) for a, b in _adjacent_pairs(human))
    skus = random_skus(len(rack_cells), seed=seed)
    width = len(str(len(rack_cells)))
    racks = {
        f"R{i + 1:0{width}d}": Rack(f"R{i + 1:0{width}d}", ids[cell], s)
        for i, (cell, s) in enumerate(zip(rack_cells, skus, strict=True))
    }
    st_width = len(str(len(station_list)))
    stations = {
        f"P{k + 1:0{st_width}d}": Station(
            f"P{k + 1:0{st_width}d}", ids[node], tuple(ids[q] for q in queue), DEFAULT_PICK_TIME_S
        )
        for k, (node, queue) in enumerate(station_list)
    }
    layout = Layout(
        name=name,
        nodes=nodes,
        lanes=lanes,
        racks=racks,
        stations=stations,
        chargers=tuple(ids[c] for c in charger_cells),
        entries=(ids[entry],),
        human_nodes=tuple(ids[(r, c)] for r, c in human_cells.tolist()),
        human_edges=human_edges,
        human_goals=tuple(ids[g] for g in goals),
    )
    validate(layout)
    return layout


def _nearest(cells: np.ndarray, col_row: tuple[float, float]) -> tuple[int, int]:
    """The (row, col) in ``cells`` nearest to the point (col, row); first on ties."""
    d2 = (cells[:, 1] - col_row[0]) ** 2 + (cells[:, 0] - col_row[1]) ** 2
    row, col = cells[int(np.argmin(d2))].tolist()
    return row, col


def _corner_goals(cells: np.ndarray, entry: tuple[int, int]) -> list[tuple[int, int]]:
    """Human cells nearest to the SW, SE, NW and NE corners of the cells' bounding box."""
    others = cells[~((cells[:, 0] == entry[0]) & (cells[:, 1] == entry[1]))]
    c0, c1 = cells[:, 1].min(), cells[:, 1].max()
    r0, r1 = cells[:, 0].min(), cells[:, 0].max()  # r1 is the bottom (south) row
    goals: list[tuple[int, int]] = []
    for corner in ((c0, r1), (c1, r1), (c0, r0), (c1, r0)):
        goal = _nearest(others, corner)
        if goal not in goals:
            goals.append(goal)
    return goals


def _adjacent_pairs(mask: np.ndarray) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """All 4-adjacent pairs of ``mask`` cells as ((row, col), (row, col)), row-major."""
    horizontal = np.argwhere(mask[:, :-1] & mask[:, 1:]).tolist()
    vertical = np.argwhere(mask[:-1, :] & mask[1:, :]).tolist()
    pairs = [((r, c), (r, c + 1)) for r, c in horizontal]
    pairs += [((r, c), (r + 1, c)) for r, c in vertical]
    pairs.sort()
    return pairs
