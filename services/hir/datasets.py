"""Walking data for evaluating intention recognition: file formats, segmentation, converters.

File formats (plain CSV / text, metres and seconds)
----------------------------------------------------
``tracks.csv``
    Header ``t,person,x,y`` and optionally a fifth column ``run``. One row per observation:
    time in s, a person (trajectory) id, position in m. A person belongs to one run (a recording
    session); runs drive the leave-one-run-out split of :mod:`services.hir.evaluation`.
``goals.csv``
    Header ``goal,x,y``: the goal ids and positions in m.
Occupancy map (``--obstacles``), a text grid::

    # comments start with '#'
    cell_size 0.5
    origin -21.0 -4.5
    map
    ....##....
    ..........

    ``origin`` is the world position of the lower-left corner of the grid; the rows after
    ``map`` run from the top (largest y) to the bottom, one character per cell: ``.`` free,
    ``#`` (or ``@``, ``T``) obstacle. Every row has the same length.

Segmentation (data README §2 and §4)
------------------------------------
Each person's track is first cut where the time step exceeds ``max_gap_s``. A *segment* is
a maximal run of points farther than ``goal_radius`` from every goal, starting when the person
leaves a goal (or where the track starts) and ending with the first point within
``goal_radius`` of a goal, which is its label. A run that ends with the track instead is kept
only if the last point is within ``end_radius`` of a goal (scenes whose given destinations lie
beyond the annotated area: "heading out through that border"), labelled with that goal;
otherwise it is dropped as ending mid-scene. Segments shorter than ``min_points`` points or
``min_length_m`` of walked path are dropped.

Converters (``aisle hir-convert``)
----------------------------------
``thor-magni``
    ``thor_magni/Scenario_5.csv`` (metres) and ``goals_positions.csv`` day 3009 (mm -> m, goal
    ids ``1``..``7``). Tracklets are read in id order; a *block* is a run of consecutive
    tracklets of one helmet with increasing time, and a recording run ends when a helmet already
    seen in it starts a new block (Time restarts each run; this gives 4 runs of 230-330 s,
    and the two helmets labelled "Group 2" walk within 1 m of each other in the same run).
    Within a block, a tracklet starting 0.4 s after the previous one ends continues its
    trajectory (§1.6). Person ids ``run2-Helmet_8-03``, runs ``run1``..``run4``.
``eth``, ``zara01``, ``zara02``
    ``obsmat.txt`` columns 3 and 5 (x, y in m), one person per pedestrian id, time = frame /
    frame step * 0.4 s, the authors' ``destinations.txt`` as goals ``d1``..``d4``; no runs.
    ``zara01``'s ``destinations.txt`` is zara02's, and the two obsmat files use different
    origins although their ``H.txt`` are equal (zara01's positions project into the image
    through ``inv(H)``, zara02's and the destinations do not; zara01 lies about 15.7 m higher
    in y): the converter moves the destinations by the offset between the two scenes'
    position extents (centres of the 2nd-98th percentile boxes) and reports it. ``eth`` also
    gets ``obstacles.txt``: the walls of ``map.png`` projected to the ground with ``H.txt``
    (pixel (row, col) -> metres) on a 0.5 m grid.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.common.errors import ConfigError

DATA_ROOT = Path("/work/shared/data")
"""Where the converters find the external data sets (see ``data/README.md``)."""
OBSTACLE_CHARS = "#@T"
FREE_CHAR = "."
ETH_UCY_STEP_S = 0.4
THOR_STEP_S = 0.4
THOR_DAY = "3009"
CONVERTERS = ("thor-magni", "eth", "zara01", "zara02")
"""Names :func:`convert` accepts."""
ETH_UCY_SCENES = {"eth": "ETH/seq_eth", "zara01": "UCY/zara01", "zara02": "UCY/zara02"}
OBSTACLE_CELL_M = 0.5
"""Cell size of the obstacle grids the converters write."""


@dataclass(frozen=True, slots=True)
class Trajectory:
    """One person's track: times (s) and ``(T, 2)`` positions (m), in time order."""

    person: str
    run: str
    t: np.ndarray
    xy: np.ndarray


@dataclass(frozen=True, slots=True)
class Segment:
    """A goal-directed piece of a trajectory and the goal it ends at."""

    person: str
    run: str
    label: str
    t: np.ndarray
    xy: np.ndarray

    @property
    def walked_m(self) -> float:
        """Length of the walked polyline in metres."""
        return float(np.hypot(*np.diff(self.xy, axis=0).T).sum())


@dataclass(frozen=True, slots=True)
class OccupancyGrid:
    """Free cells of a map: ``free[row, col]``, row 0 at the bottom (smallest y)."""

    free: np.ndarray
    cell_size: float
    origin: tuple[float, float]

    @classmethod
    def open_space(cls, points: np.ndarray, cell_size: float, margin: float = 1.0) -> OccupancyGrid:
        """An all-free grid covering the bounding box of ``points`` plus ``margin``."""
        low = points.min(axis=0) - margin
        high = points.max(axis=0) + margin
        cols, rows = np.ceil((high - low) / cell_size).astype(int)
        return cls(np.ones((rows, cols), dtype=bool), cell_size, (float(low[0]), float(low[1])))


@dataclass(slots=True)
class SegmentationStats:
    """What segmentation kept and dropped."""

    pieces: int = 0
    segments: int = 0
    by_end_radius: int = 0
    dropped_mid_scene: int = 0
    dropped_short: int = 0
    labels: Counter[str] = field(default_factory=Counter)

    def as_dict(self) -> dict[str, object]:
        """JSON-friendly form."""
        return {
            "pieces": self.pieces,
            "segments": self.segments,
            "labelled_at_track_end": self.by_end_radius,
            "dropped_mid_scene": self.dropped_mid_scene,
            "dropped_short": self.dropped_short,
            "labels": dict(sorted(self.labels.items())),
        }


@dataclass(frozen=True, slots=True)
class Dataset:
    """Converted data: trajectories, goals, an optional obstacle grid and notes on the source."""

    trajectories: list[Trajectory]
    goals: dict[str, tuple[float, float]]
    obstacles: OccupancyGrid | None = None
    notes: tuple[str, ...] = ()


# --------------------------------------------------------------------------- files


def read_tracks(path: str | Path) -> list[Trajectory]:
    """Read ``tracks.csv`` (``t,person,x,y[,run]``); trajectories sorted by time."""
    rows: dict[str, list[tuple[float, float, float]]] = {}
    runs: dict[str, str] = {}
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        missing = {"t", "person", "x", "y"} - set(reader.fieldnames or ())
        if missing:
            raise ConfigError(f"{path}: missing column(s) {sorted(missing)}")
        for line, row in enumerate(reader, start=2):
            person, run = row["person"], row.get("run") or ""
            try:
                rows.setdefault(person, []).append(
                    (float(row["t"]), float(row["x"]), float(row["y"]))
                )
            except (TypeError, ValueError):
                raise ConfigError(f"{path}:{line}: t, x and y must be numbers") from None
            if runs.setdefault(person, run) != run:
                raise ConfigError(f"{path}:{line}: person {person!r} appears in two runs")
    trajectories = []
    for person, values in rows.items():
        array = np.array(sorted(values))
        trajectories.append(Trajectory(person, runs[person], array[:, 0], array[:, 1:]))
    return trajectories


def write_tracks(path: str | Path, trajectories: Iterable[Trajectory]) -> None:
    """Write ``tracks.csv`` with a ``run`` column."""
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["t", "person", "x", "y", "run"])
        for trajectory in trajectories:
            for t, (x, y) in zip(trajectory.t, trajectory.xy, strict=True):
                writer.writerow(
                    [f"{t:.3f}", trajectory.person, f"{x:.4f}", f"{y:.4f}", trajectory.run]
                )


def read_goals(path: str | Path) -> dict[str, tuple[float, float]]:
    """Read ``goals.csv`` (``goal,x,y``), in file order."""
    goals: dict[str, tuple[float, float]] = {}
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        missing = {"goal", "x", "y"} - set(reader.fieldnames or ())
        if missing:
            raise ConfigError(f"{path}: missing column(s) {sorted(missing)}")
        for line, row in enumerate(reader, start=2):
            try:
                goals[row["goal"]] = (float(row["x"]), float(row["y"]))
            except (TypeError, ValueError):
                raise ConfigError(f"{path}:{line}: x and y must be numbers") from None
    if not goals:
        raise ConfigError(f"{path}: no goals")
    return goals


def write_goals(path: str | Path, goals: dict[str, tuple[float, float]]) -> None:
    """Write ``goals.csv``."""
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["goal", "x", "y"])
        for goal, (x, y) in goals.items():
            writer.writerow([goal, f"{x:.4f}", f"{y:.4f}"])


def read_occupancy(path: str | Path) -> OccupancyGrid:
    """Read the text occupancy format of the module docstring."""
    header: dict[str, list[str]] = {}
    rows: list[str] = []
    in_map = False
    for raw in Path(path).read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if in_map:
            rows.append(line)
        elif line == "map":
            in_map = True
        else:
            key, *values = line.split()
            header[key] = values
    try:
        cell_size = float(header["cell_size"][0])
        origin = (float(header["origin"][0]), float(header["origin"][1]))
    except (KeyError, IndexError, ValueError):
        raise ConfigError(f"{path}: need 'cell_size S' and 'origin X Y' before 'map'") from None
    if not rows or len({len(r) for r in rows}) != 1:
        raise ConfigError(f"{path}: the map rows must be present and equally long")
    unknown = set("".join(rows)) - set(FREE_CHAR + OBSTACLE_CHARS)
    if unknown:
        raise ConfigError(f"{path}: unknown map character(s) {sorted(unknown)}")
    free = np.array([[ch == FREE_CHAR for ch in row] for row in reversed(rows)])
    return OccupancyGrid(free, cell_size, origin)


def write_occupancy(path: str | Path, grid: OccupancyGrid) -> None:
    """Write an :class:`OccupancyGrid` in the text format (top row first)."""
    lines = [
        "# aisle occupancy grid: '.' free, '#' obstacle; first map row is the top (largest y)",
        f"cell_size {grid.cell_size:g}",
        f"origin {grid.origin[0]:.4f} {grid.origin[1]:.4f}",
        "map",
    ]
    lines += ["".join(FREE_CHAR if f else "#" for f in row) for row in grid.free[::-1]]
    Path(path).write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------- segmentation


def segment_trajectories(
    trajectories: Sequence[Trajectory],
    goals: dict[str, tuple[float, float]],
    *,
    goal_radius: float = 1.0,
    end_radius: float | None = None,
    min_points: int = 8,
    min_length_m: float = 3.0,
    max_gap_s: float | None = None,
) -> tuple[list[Segment], SegmentationStats]:
    """Split tracks into goal-directed segments (module docstring, *Segmentation*).

    ``end_radius`` defaults to ``goal_radius``; ``max_gap_s`` to twice the median time step.
    """
    names = list(goals)
    goal_xy = np.array([goals[n] for n in names])
    end_radius = goal_radius if end_radius is None else end_radius
    if max_gap_s is None:
        steps = np.concatenate([np.diff(tr.t) for tr in trajectories if len(tr.t) > 1] or [[1.0]])
        max_gap_s = 2.0 * float(np.median(steps))
    stats = SegmentationStats()
    segments: list[Segment] = []
    for trajectory in trajectories:
        cuts = np.flatnonzero(np.diff(trajectory.t) > max_gap_s) + 1
        for piece in np.split(np.arange(len(trajectory.t)), cuts):
            stats.pieces += 1
            xy = trajectory.xy[piece]
            gaps = np.hypot(*(xy[:, None, :] - goal_xy[None]).transpose(2, 0, 1))
            nearest = np.argmin(gaps, axis=1)
            near = gaps[np.arange(len(xy)), nearest] < goal_radius
            for start, stop in _runs(~near):
                if stop < len(xy):  # arrives at a goal: the arrival point closes the segment
                    label, last = names[nearest[stop]], stop
                elif gaps[stop - 1, nearest[stop - 1]] <= end_radius:
                    label, last = names[nearest[stop - 1]], stop - 1
                    stats.by_end_radius += 1
                else:
                    stats.dropped_mid_scene += 1
                    continue
                rows = piece[start : last + 1]
                segment = Segment(
                    trajectory.person,
                    trajectory.run,
                    label,
                    trajectory.t[rows],
                    trajectory.xy[rows],
                )
                if len(rows) < min_points or segment.walked_m < min_length_m:
                    stats.dropped_short += 1
                    continue
                segments.append(segment)
                stats.labels[label] += 1
    stats.segments = len(segments)
    return segments, stats


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of every maximal run of True in ``mask``."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


# --------------------------------------------------------------------------- converters


def convert(name: str, data_root: str | Path = DATA_ROOT) -> Dataset:
    """Convert one external data set (``thor-magni``, ``eth``, ``zara01``, ``zara02``)."""
    root = Path(data_root)
    if name == "thor-magni":
        return convert_thor_magni(root / "thor_magni")
    if name in ETH_UCY_SCENES:
        return convert_eth_ucy(name, root / "eth_ucy_original")
    raise ConfigError(f"unknown data set {name!r}; known: {', '.join(CONVERTERS)}")


def save_dataset(dataset: Dataset, out: str | Path) -> list[Path]:
    """Write ``tracks.csv``, ``goals.csv`` and, if any, ``obstacles.txt`` into ``out``."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    written = [folder / "tracks.csv", folder / "goals.csv"]
    write_tracks(written[0], dataset.trajectories)
    write_goals(written[1], dataset.goals)
    if dataset.obstacles is not None:
        written.append(folder / "obstacles.txt")
        write_occupancy(written[2], dataset.obstacles)
    return written


def convert_thor_magni(folder: Path) -> Dataset:
    """THÖR-MAGNI Scenario 5 (module docstring, *Converters*)."""
    tracklets: dict[float, list[dict[str, str]]] = {}
    with open(_need(folder / "Scenario_5.csv"), newline="") as handle:
        for row in csv.DictReader(handle):
            tracklets.setdefault(float(row["tracklet_id"]), []).append(row)
    goals = {}
    with open(_need(folder / "goals_positions.csv"), newline="") as handle:
        for row in csv.DictReader(handle):
            if row["day"] == THOR_DAY:
                goals[row["goal"]] = (float(row["x"]) / 1000.0, float(row["y"]) / 1000.0)
    pieces: dict[tuple[int, str, int], list[tuple[float, float, float]]] = {}
    run, seen_in_run, piece = 0, set(), 0
    helmet, previous_end = "", -math.inf
    for _, rows in sorted(tracklets.items()):
        agent = rows[0]["ag_id"]
        times = [float(r["Time"]) for r in rows]
        if agent != helmet or times[0] <= previous_end:  # a new block
            if run == 0 or agent in seen_in_run:  # a helmet seen again: a new run
                run, seen_in_run = run + 1, set()
            seen_in_run.add(agent)
            helmet, piece = agent, 0
        elif abs(times[0] - (previous_end + THOR_STEP_S)) > 0.05:  # a gap: a new trajectory
            piece += 1
        points = pieces.setdefault((run, agent, piece), [])
        points.extend((t, float(r["x"]), float(r["y"])) for t, r in zip(times, rows, strict=True))
        previous_end = times[-1]
    trajectories = []
    for (run_number, agent, number), points in pieces.items():
        array = np.array(points)
        person = f"run{run_number}-{agent}-{number:02d}"
        trajectories.append(Trajectory(person, f"run{run_number}", array[:, 0], array[:, 1:]))
    notes = (
        f"THÖR-MAGNI Scenario 5: {len(tracklets)} tracklets -> {len(trajectories)} trajectories "
        f"in {run} runs; goals of day {THOR_DAY} (mm -> m)",
    )
    return Dataset(trajectories, goals, None, notes)


def convert_eth_ucy(name: str, folder: Path) -> Dataset:
    """ETH ``seq_eth`` or UCY ``zara01`` / ``zara02`` (module docstring, *Converters*)."""
    scene = folder / ETH_UCY_SCENES[name]
    table = np.loadtxt(_need(scene / "obsmat.txt"))
    destinations = np.loadtxt(_need(scene / "destinations.txt")).reshape(-1, 2)
    frames = table[:, 0]
    ids = table[:, 1]
    order = np.lexsort((frames, ids))
    table = table[order]
    per_person = np.split(table, np.flatnonzero(np.diff(table[:, 1])) + 1)
    steps = np.concatenate([np.diff(p[:, 0]) for p in per_person if len(p) > 1])
    frame_step = float(np.median(steps))
    trajectories = [
        Trajectory(
            f"{int(p[0, 1])}",
            "",
            (p[:, 0] - frames.min()) / frame_step * ETH_UCY_STEP_S,
            p[:, [2, 4]],
        )
        for p in per_person
    ]
    notes = [f"{name}: {len(trajectories)} pedestrians, frame step {frame_step:g} = 0.4 s"]
    if name == "zara01":
        reference = np.loadtxt(_need(folder / ETH_UCY_SCENES["zara02"] / "obsmat.txt"))
        offset = _extent_centre(table[:, [2, 4]]) - _extent_centre(reference[:, [2, 4]])
        destinations = destinations + offset
        notes.append(
            f"zara01: destinations.txt is zara02's; moved by ({offset[0]:+.2f}, "
            f"{offset[1]:+.2f}) m, the offset between the scenes' position extents"
        )
    goals = {f"d{i + 1}": (float(x), float(y)) for i, (x, y) in enumerate(destinations)}
    obstacles = None
    if name == "eth":
        everything = np.vstack([table[:, [2, 4]], destinations])
        obstacles = _eth_walls(scene, everything)
        notes.append(
            f"eth: walls of map.png on a {obstacles.cell_size:g} m grid, "
            f"{int((~obstacles.free).sum())} obstacle cells"
        )
    return Dataset(trajectories, goals, obstacles, tuple(notes))


def _extent_centre(points: np.ndarray) -> np.ndarray:
    low, high = np.percentile(points, [2, 98], axis=0)
    return (low + high) / 2.0


def _eth_walls(scene: Path, points: np.ndarray) -> OccupancyGrid:
    """The ETH wall pixels projected to the ground plane, rasterised on an open grid."""
    from matplotlib.image import imread

    image = imread(_need(scene / "map.png"))
    if image.ndim == 3:
        image = image[..., :3].mean(axis=2)
    homography = np.loadtxt(_need(scene / "H.txt"))
    rows, cols = np.nonzero(image > 0.5)
    ground = homography @ np.vstack([rows, cols, np.ones(len(rows))])
    walls = (ground[:2] / ground[2]).T
    grid = OccupancyGrid.open_space(np.vstack([points, walls]), OBSTACLE_CELL_M)
    cell = np.floor((walls - np.array(grid.origin)) / grid.cell_size).astype(int)
    free = grid.free.copy()
    free[cell[:, 1], cell[:, 0]] = False
    return OccupancyGrid(free, grid.cell_size, grid.origin)


def _need(path: Path) -> Path:
    if not path.is_file():
        raise ConfigError(f"missing data file {path}")
    return path
