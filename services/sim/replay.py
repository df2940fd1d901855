"""Replays of recorded runs (pure: no zenoh): load an ``aisle sim --record`` file and draw it.

:func:`load_record` reads the JSON-lines record (format in ``docs/scenario-format.md``) into a
:class:`Record` of numpy arrays, one row per cycle; :func:`render_replay_png` draws a run (or a
time window of it) as one figure over the warehouse; :func:`render_replay_gif` animates it.

Robots and humans are columns in the order of the header's id lists. A robot or human missing
from a cycle has NaN coordinates there (and zero / empty values in the other columns).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgba
from matplotlib.lines import Line2D
from PIL import Image

from services.common.errors import AisleError
from services.common.layout import Layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.render import draw_layout

ROBOT_FIELDS = ("id", "x", "y", "heading", "motion", "resource", "carried_rack", "plan_id")
"""The columns of a robot row of a cycle line."""

HUMAN_FIELDS = ("id", "x", "y", "activity", "deviating", "deviation_target", "plan_id")
"""The columns of a human row of a cycle line."""

_EVENT_META = frozenset({"seq", "sim_ms"})

# Drawing style.
_DEVIATION = "#e31a1c"
_ENCOUNTER = "#ff9f00"
_COLLISION = "#111111"
_HUMAN_COLOURS = ("#252525", "#6a3d9a", "#8c510a", "#1f4e9c", "#01665e", "#c51b7d")
_PANEL_SERIES = (  # event kind, label, colour
    ("encounter", "encounters", _ENCOUNTER),
    ("collision", "collisions", _COLLISION),
    ("rack_delivered", "robot deliveries", "#1f77b4"),
    ("human_task_done", "human deliveries", "#2ca02c"),
)
_TRAIL_S = 5.0  # GIF: seconds of trail behind every robot and human
_FLASH_S = 2.0  # GIF: how long an encounter or collision marker stays (fading)


class RecordError(AisleError, ValueError):
    """A malformed record file, or a request it cannot answer; names the file and line."""


@dataclass(frozen=True, slots=True)
class RecordEvent:
    """An event of the run.

    ``kind`` is the Event's oneof field (``encounter``, ``collision``, ...), ``data`` that
    field as recorded (int64 fields stay strings, as protobuf's JSON mapping writes them) and
    ``frame`` the index of the cycle line that reported it (into :attr:`Record.t_ms`).
    """

    seq: int
    sim_ms: int
    kind: str
    data: dict[str, Any]
    frame: int


@dataclass(frozen=True, slots=True)
class RobotTracks:
    """Every robot at every cycle: ``[k, i]`` is robot ``ids[i]`` after cycle ``k``."""

    ids: tuple[str, ...]
    xy: np.ndarray  # (T, R, 2) float, metres
    heading: np.ndarray  # (T, R) float, radians
    motion: np.ndarray  # (T, R) int, MotionState
    resource: np.ndarray  # (T, R) str (object): node id or "a|b" lane
    carried_rack: np.ndarray  # (T, R) str (object): "" when unloaded
    plan_id: np.ndarray  # (T, R) str (object)


@dataclass(frozen=True, slots=True)
class HumanTracks:
    """Every worker at every cycle: ``[k, j]`` is worker ``ids[j]`` after cycle ``k``."""

    ids: tuple[str, ...]
    xy: np.ndarray  # (T, H, 2) float, metres
    activity: np.ndarray  # (T, H) int, HumanActivity
    deviating: np.ndarray  # (T, H) bool
    deviation_target: np.ndarray  # (T, H) str (object): "" unless deviating
    plan_id: np.ndarray  # (T, H) str (object)


@dataclass(frozen=True, slots=True)
class Record:
    """A recorded run: the header, per-cycle tracks, the events and the final counters.

    ``counters`` come from the end line (the whole run) and are None when the record has no
    end line (a run that was cut off).
    """

    path: Path
    header: dict[str, Any]
    t_ms: np.ndarray  # (T,) int64: sim time after each cycle
    robots: RobotTracks
    humans: HumanTracks
    events: tuple[RecordEvent, ...]
    counters: dict[str, int] | None

    @property
    def duration_s(self) -> float:
        """Sim seconds from the start of the first recorded cycle to the end of the last."""
        if not len(self.t_ms):
            return 0.0
        return float(self.t_ms[-1] - self.t_ms[0] + self.period_ms) / 1000.0

    @property
    def period_ms(self) -> int:
        """The cycle length of the run."""
        return int(self.header.get("period_ms", 100))

    def events_of(self, kind: str) -> list[RecordEvent]:
        """The events of one kind, in order."""
        return [e for e in self.events if e.kind == kind]

    def between(self, t_from_s: float | None = None, t_to_s: float | None = None) -> Record:
        """The cycles with ``t_from_s <= t <= t_to_s`` (either end open when None).

        Raises RecordError when no cycle falls in the window. The counters stay those of the
        whole run.
        """
        if t_from_s is None and t_to_s is None:
            return self
        t = self.t_ms
        lo = 0 if t_from_s is None else int(np.searchsorted(t, t_from_s * 1000, "left"))
        hi = len(t) if t_to_s is None else int(np.searchsorted(t, t_to_s * 1000, "right"))
        if hi <= lo:
            wanted = " and ".join(
                f"{word} {value:g} s"
                for word, value in (("from", t_from_s), ("up to", t_to_s))
                if value is not None
            )
            span = f"t = {t[0] / 1000:g}-{t[-1] / 1000:g} s" if len(t) else "no cycles"
            raise RecordError(f"{self.path}: no cycle {wanted} (the record has {span})")
        window = slice(lo, hi)
        r, h = self.robots, self.humans
        return Record(
            path=self.path,
            header=self.header,
            t_ms=t[window],
            robots=RobotTracks(
                r.ids,
                r.xy[window],
                r.heading[window],
                r.motion[window],
                r.resource[window],
                r.carried_rack[window],
                r.plan_id[window],
            ),
            humans=HumanTracks(
                h.ids,
                h.xy[window],
                h.activity[window],
                h.deviating[window],
                h.deviation_target[window],
                h.plan_id[window],
            ),
            events=tuple(
                RecordEvent(e.seq, e.sim_ms, e.kind, e.data, e.frame - lo)
                for e in self.events
                if lo <= e.frame < hi
            ),
            counters=self.counters,
        )

    def summary(self) -> str:
        """A few lines for people: the run, its length, its counters and its events."""
        head = self.header
        start = float(self.t_ms[0] - self.period_ms) / 1000 if len(self.t_ms) else 0.0
        lines = [
            f"run '{head.get('scenario', '?')}' (seed {head.get('seed', '?')}, layout "
            f"{head.get('layout', '?')}, {head.get('clock', '?')} clock): "
            f"{self.duration_s:g} s from t = {start:g} s, {len(self.t_ms)} cycles of "
            f"{self.period_ms} ms, {len(self.robots.ids)} robots, {len(self.humans.ids)} humans",
        ]
        if self.counters is None:
            lines.append("counters: none (no end line: the run was cut off)")
        else:
            lines.append("counters: " + ", ".join(f"{k} {v}" for k, v in self.counters.items()))
        kinds: dict[str, int] = {}
        for event in self.events:
            kinds[event.kind] = kinds.get(event.kind, 0) + 1
        lines.append(
            "events: " + (", ".join(f"{k} {v}" for k, v in sorted(kinds.items())) or "none")
        )
        deviating = self.humans.deviating
        seconds = float(deviating.sum()) * self.period_ms / 1000
        lines.append(
            f"deviations: {_deviation_count(deviating)} ({seconds:g} human-seconds off plan)"
        )
        return "\n".join(lines)


def _deviation_count(deviating: np.ndarray) -> int:
    """How many stretches off plan a ``(T, H)`` deviating mask holds."""
    if not deviating.size:
        return 0
    return int((np.diff(deviating.astype(np.int8), axis=0) == 1).sum() + deviating[0].sum())


# --------------------------------------------------------------------------------- loading


class _Parser:
    """Turns the lines of a record into a :class:`Record`, checking each line."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.header: dict[str, Any] | None = None
        self.robot_index: dict[str, int] = {}
        self.human_index: dict[str, int] = {}
        self.times: list[int] = []
        self.robot_num: list[np.ndarray] = []
        self.robot_motion: list[np.ndarray] = []
        self.robot_str: list[np.ndarray] = []
        self.human_num: list[np.ndarray] = []
        self.human_flags: list[np.ndarray] = []
        self.human_str: list[np.ndarray] = []
        self.events: list[RecordEvent] = []
        self.counters: dict[str, int] | None = None
        self.lineno = 0

    def error(self, message: str) -> RecordError:
        return RecordError(f"{self.path}:{self.lineno}: {message}")

    def feed(self, lineno: int, line: str) -> None:
        self.lineno = lineno
        try:
            data = json.loads(line)
        except json.JSONDecodeError as exc:
            raise self.error(f"invalid JSON: {exc.msg} (column {exc.colno})") from exc
        if not isinstance(data, dict):
            raise self.error(f"expected a JSON object, got {type(data).__name__}")
        kind = data.get("kind")
        if self.counters is not None:
            raise self.error(f"{kind!r} line after the end line")
        if kind == "header":
            self._header(data)
        elif self.header is None:
            raise self.error(f"the first line must be the header, got kind {kind!r}")
        elif kind == "cycle":
            self._cycle(data)
        elif kind == "end":
            self._end(data)
        else:
            raise self.error(f"unknown line kind {kind!r} (header, cycle or end)")

    def _header(self, data: dict[str, Any]) -> None:
        if self.header is not None:
            raise self.error("a second header line")
        robots, humans = data.get("robots"), data.get("humans")
        for name, ids in (("robots", robots), ("humans", humans)):
            if not isinstance(ids, list) or not all(isinstance(i, str) for i in ids):
                raise self.error(f"header: {name!r} must be a list of ids")
        period = data.get("period_ms", 100)
        if not isinstance(period, int) or period <= 0:
            raise self.error(f"header: period_ms must be a positive integer, got {period!r}")
        assert isinstance(robots, list) and isinstance(humans, list)
        self.robot_index = {rid: i for i, rid in enumerate(robots)}
        self.human_index = {hid: j for j, hid in enumerate(humans)}
        self.header = data

    def _cycle(self, data: dict[str, Any]) -> None:
        t = data.get("t")
        if not isinstance(t, int):
            raise self.error(f"cycle: 't' must be an integer of sim ms, got {t!r}")
        if self.times and t <= self.times[-1]:
            raise self.error(f"cycle: t = {t} does not follow t = {self.times[-1]}")
        n_r, n_h = len(self.robot_index), len(self.human_index)
        r_num = np.full((n_r, 3), np.nan)
        r_motion = np.zeros(n_r, dtype=np.int16)
        r_str = np.full((n_r, 3), "", dtype=object)
        h_num = np.full((n_h, 2), np.nan)
        h_flags = np.zeros((n_h, 2), dtype=np.int16)  # activity, deviating
        h_str = np.full((n_h, 2), "", dtype=object)
        for i, row, where in self._rows(data, "robots", ROBOT_FIELDS, self.robot_index):
            try:
                r_num[i] = _numbers(row[1:4])
                r_motion[i] = _integer(row[4])
                r_str[i] = _strings(row[5:8])
            except TypeError as exc:
                raise self.error(f"{where}: {exc}") from exc
        for j, row, where in self._rows(data, "humans", HUMAN_FIELDS, self.human_index):
            try:
                h_num[j] = _numbers(row[1:3])
                h_flags[j] = (_integer(row[3]), _flag(row[4]))
                h_str[j] = _strings(row[5:7])
            except TypeError as exc:
                raise self.error(f"{where}: {exc}") from exc
        frame = len(self.times)
        events = data.get("events", [])
        if not isinstance(events, list):
            raise self.error("cycle: 'events' must be a list")
        for n, event in enumerate(events):
            self.events.append(self._event(event, n, frame))
        self.times.append(t)
        self.robot_num.append(r_num)
        self.robot_motion.append(r_motion)
        self.robot_str.append(r_str)
        self.human_num.append(h_num)
        self.human_flags.append(h_flags)
        self.human_str.append(h_str)

    def _rows(
        self, data: dict[str, Any], key: str, fields: Sequence[str], index: dict[str, int]
    ) -> list[tuple[int, list[Any], str]]:
        """The rows of ``data[key]`` with their column and name, each row's shape checked."""
        rows = data.get(key)
        if not isinstance(rows, list):
            raise self.error(f"cycle: {key!r} must be a list of rows")
        checked = []
        for n, row in enumerate(rows):
            where = f"cycle: {key}[{n}]"
            if not isinstance(row, list) or len(row) != len(fields):
                raise self.error(f"{where} must be a list [{', '.join(fields)}], got {row!r}")
            if row[0] not in index:
                raise self.error(f"{where}: id {row[0]!r} is not in the header's {key!r}")
            checked.append((index[row[0]], row, where))
        return checked

    def _event(self, event: object, n: int, frame: int) -> RecordEvent:
        where = f"cycle: events[{n}]"
        if not isinstance(event, dict):
            raise self.error(f"{where} must be an object, got {event!r}")
        kinds = [k for k in event if k not in _EVENT_META]
        if len(kinds) != 1 or not isinstance(event[kinds[0]], dict):
            raise self.error(f"{where} must hold exactly one event kind, got keys {sorted(event)}")
        try:
            seq, sim_ms = int(event.get("seq", 0)), int(event.get("sim_ms", 0))
        except (TypeError, ValueError) as exc:
            raise self.error(f"{where}: seq and sim_ms must be integers") from exc
        return RecordEvent(seq, sim_ms, kinds[0], event[kinds[0]], frame)

    def _end(self, data: dict[str, Any]) -> None:
        counters = data.get("counters", {})
        if not isinstance(counters, dict):
            raise self.error("end: 'counters' must be an object")
        try:
            self.counters = {str(k): int(v) for k, v in counters.items()}
        except (TypeError, ValueError) as exc:
            raise self.error(f"end: counters must be integers: {exc}") from exc

    def finish(self) -> Record:
        if self.header is None:
            raise RecordError(f"{self.path}: empty record (no header line)")
        n_r, n_h = len(self.robot_index), len(self.human_index)
        r_num = _stack(self.robot_num, (n_r, 3), float)
        r_str = _stack(self.robot_str, (n_r, 3), object)
        h_num = _stack(self.human_num, (n_h, 2), float)
        h_flags = _stack(self.human_flags, (n_h, 2), np.int16)
        h_str = _stack(self.human_str, (n_h, 2), object)
        return Record(
            path=self.path,
            header=self.header,
            t_ms=np.array(self.times, dtype=np.int64),
            robots=RobotTracks(
                ids=tuple(self.robot_index),
                xy=r_num[..., :2],
                heading=r_num[..., 2],
                motion=_stack(self.robot_motion, (n_r,), np.int16),
                resource=r_str[..., 0],
                carried_rack=r_str[..., 1],
                plan_id=r_str[..., 2],
            ),
            humans=HumanTracks(
                ids=tuple(self.human_index),
                xy=h_num,
                activity=h_flags[..., 0],
                deviating=h_flags[..., 1].astype(bool),
                deviation_target=h_str[..., 0],
                plan_id=h_str[..., 1],
            ),
            events=tuple(self.events),
            counters=self.counters,
        )


def _numbers(values: list[Any]) -> list[float]:
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        raise TypeError(f"expected numbers, got {values!r}")
    return [float(v) for v in values]


def _integer(value: Any) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise TypeError(f"expected an enum integer, got {value!r}")
    return value


def _flag(value: Any) -> int:
    if not isinstance(value, bool):
        raise TypeError(f"expected true or false, got {value!r}")
    return int(value)


def _strings(values: list[Any]) -> list[str]:
    if not all(isinstance(v, str) for v in values):
        raise TypeError(f"expected strings, got {values!r}")
    return list(values)


def _stack(rows: list[np.ndarray], shape: tuple[int, ...], dtype: Any) -> np.ndarray:
    return np.stack(rows) if rows else np.zeros((0, *shape), dtype=dtype)


def load_record(path: str | Path) -> Record:
    """Load a record written by ``aisle sim --record``; raises RecordError naming the line.

    Blank lines are skipped; a record without an end line (a run cut off) loads with
    ``counters`` None.
    """
    path = Path(path)
    parser = _Parser(path)
    try:
        with path.open(encoding="utf-8") as lines:
            for lineno, line in enumerate(lines, start=1):
                if line.strip():
                    parser.feed(lineno, line)
    except OSError as exc:
        raise RecordError(f"{path}: cannot read record: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise RecordError(f"{path}: not a UTF-8 text file: {exc.reason}") from exc
    return parser.finish()


# ------------------------------------------------------------------------------- rendering


def _robot_colours(n: int) -> list[tuple[float, ...]]:
    cmap = plt.get_cmap("tab20")
    return [cmap((2 * i) % 20 + (i // 10) % 2) for i in range(n)]  # strong shades first


def _key(label: str, **style: Any) -> Line2D:
    """A legend entry: an empty line with ``style``."""
    return Line2D([], [], label=label, **style)


def _human_colour(j: int) -> str:
    return _HUMAN_COLOURS[j % len(_HUMAN_COLOURS)]


def _nonempty(record: Record, t_from: float | None, t_to: float | None) -> Record:
    window = record.between(t_from, t_to)
    if not len(window.t_ms):
        raise RecordError(f"{record.path}: the record has no cycles to draw")
    return window


def _event_points(record: Record, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Where (midpoint of the two parties) and when (``t_ms`` of its cycle) each event was.

    ``kind`` is ``encounter`` (robot and human) or ``collision`` (two robots); events whose
    parties are not in the record are left out.
    """
    robots = {rid: i for i, rid in enumerate(record.robots.ids)}
    humans = {hid: j for j, hid in enumerate(record.humans.ids)}
    points, times = [], []
    for event in record.events_of(kind):
        k = event.frame
        if kind == "encounter":
            a = robots.get(event.data.get("robot_id", ""))
            b = humans.get(event.data.get("human_id", ""))
            if a is None or b is None:
                continue
            p, q = record.robots.xy[k, a], record.humans.xy[k, b]
        else:
            a = robots.get(event.data.get("robot_a", ""))
            b = robots.get(event.data.get("robot_b", ""))
            if a is None or b is None:
                continue
            p, q = record.robots.xy[k, a], record.robots.xy[k, b]
        points.append((p + q) / 2)
        times.append(record.t_ms[k])
    xy = np.array(points, dtype=float).reshape(-1, 2)
    keep = ~np.isnan(xy).any(axis=1)
    return xy[keep], np.array(times, dtype=np.int64)[keep]


def _deviation_targets(record: Record, layout: Layout) -> np.ndarray:
    """The positions of the distinct deviation targets of the record's workers."""
    targets = sorted(set(record.humans.deviation_target[record.humans.deviating].tolist()))
    xy = [(layout.nodes[t].x, layout.nodes[t].y) for t in targets if t in layout.nodes]
    return np.array(xy, dtype=float).reshape(-1, 2)


def _deviation_spans(record: Record) -> list[tuple[float, float]]:
    """Intervals (sim seconds, of the cycles' ``t``) in which at least one worker deviated."""
    if not record.humans.deviating.size:
        return []
    any_dev = record.humans.deviating.any(axis=1).astype(np.int8)
    edges = np.diff(np.concatenate(([0], any_dev, [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    t = record.t_ms / 1000
    return [(t[a], t[b]) for a, b in zip(starts, ends, strict=True)]


def _map_size(layout: Layout, max_width: float, min_width: float) -> tuple[float, float]:
    """Inches (width, height) of a map axes that keeps the layout's aspect."""
    pos = layout.positions()
    span = (pos.max(axis=0) - pos.min(axis=0) + 2.0) if len(pos) else np.ones(2)
    width = float(np.clip(span[0] * 0.42, min_width, max_width))
    height = width * span[1] / span[0]
    if height > max_width * 0.75:  # a tall map: fit the height instead
        height = max_width * 0.75
        width = max(min_width, height * span[0] / span[1])
    return width, height


def render_replay_png(
    record: Record,
    layout: Layout,
    out: str | Path,
    *,
    t_from: float | None = None,
    t_to: float | None = None,
) -> Path:
    """Draw a run (or the window ``t_from`` .. ``t_to`` sim seconds) to the PNG ``out``.

    Over the faded warehouse: each robot's trajectory as a thin line in its own colour, each
    worker's as a thick line with the stretches off plan red and dashed and the deviation
    targets marked, encounters and collisions as markers; below, a panel of the cumulative
    encounters, collisions and deliveries over time with the deviations shaded. Returns the path.
    """
    rec = _nonempty(record, t_from, t_to)
    out = Path(out)
    map_w, map_h = _map_size(layout, max_width=20.0, min_width=9.0)
    fig = plt.figure(figsize=(map_w + 3.6, map_h + 3.6), dpi=100, layout="constrained")
    grid = fig.add_gridspec(2, 1, height_ratios=[map_h, 2.3])
    ax = fig.add_subplot(grid[0])
    panel = fig.add_subplot(grid[1])
    handles = draw_layout(ax, layout, faded=True)

    robot_colours = _robot_colours(len(rec.robots.ids))
    for i, colour in enumerate(robot_colours):
        xy = rec.robots.xy[:, i]
        ax.plot(*xy.T, color=colour, lw=1.0, alpha=0.85, zorder=3)
    for j, hid in enumerate(rec.humans.ids):
        xy = rec.humans.xy[:, j]
        colour = _human_colour(j)
        ax.plot(*xy.T, color=colour, lw=3.0, alpha=0.75, solid_capstyle="round", zorder=4)
        off = rec.humans.deviating[:, j]
        off = off | np.r_[off[1:], False] | np.r_[False, off[:-1]]  # join stretches to the line
        dev = np.where(off[:, None], xy, np.nan)
        ax.plot(*dev.T, color=_DEVIATION, lw=1.8, ls=(0, (4, 3)), zorder=5)
        last = xy[~np.isnan(xy).any(axis=1)]
        if len(last):
            ax.annotate(
                hid,
                last[-1],
                xytext=(6, 6),
                textcoords="offset points",
                fontsize=9,
                fontweight="bold",
                color=colour,
                zorder=8,
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": colour, "alpha": 0.85},
            )
    targets = _deviation_targets(rec, layout)
    encounters, _ = _event_points(rec, "encounter")
    collisions, _ = _event_points(rec, "collision")
    ax.scatter(
        *targets.T, marker="D", s=70, facecolors="none", edgecolors=_DEVIATION, lw=2, zorder=6
    )
    ax.scatter(*collisions.T, marker="X", s=60, c=_COLLISION, edgecolors="white", lw=0.6, zorder=7)
    ax.scatter(*encounters.T, marker="*", s=190, c=_ENCOUNTER, edgecolors="black", lw=0.7, zorder=7)

    n_robots, n_humans = len(rec.robots.ids), len(rec.humans.ids)
    handles = [
        _key(f"robot trajectory ({n_robots}, one colour each)", color=robot_colours[0], lw=1.0)
        if robot_colours
        else _key("no robots", color="grey"),
        _key(f"human trajectory ({n_humans})", color=_human_colour(0), lw=3.0, alpha=0.75),
        _key(
            f"human deviating ({_deviation_count(rec.humans.deviating)}x)",
            color=_DEVIATION,
            lw=1.8,
            ls=(0, (4, 3)),
        ),
        _key(
            f"deviation target ({len(targets)})",
            ls="",
            marker="D",
            ms=8,
            mfc="none",
            mec=_DEVIATION,
            mew=2,
        ),
        _key(f"encounter ({len(encounters)})", ls="", marker="*", ms=14, mfc=_ENCOUNTER, mec="k"),
        _key(f"collision ({len(collisions)})", ls="", marker="X", ms=9, mfc=_COLLISION, mec="w"),
        *handles,
    ]
    fig.legend(handles=handles, loc="outside right upper", fontsize=9)
    t0, t1 = rec.t_ms[0] / 1000, rec.t_ms[-1] / 1000
    head = rec.header
    ax.set_title(
        f"{head.get('scenario', 'run')} (seed {head.get('seed', '?')}) on layout "
        f"'{layout.name}': t = {t0:g}-{t1:g} s",
        fontsize=13,
    )
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    _draw_panel(panel, rec, (t0, t1))
    fig.savefig(out)
    plt.close(fig)
    return out


def _draw_panel(panel: Axes, rec: Record, span: tuple[float, float]) -> None:
    """Cumulative event counts over time, deviations shaded."""
    for a, b in _deviation_spans(rec):
        panel.axvspan(a, b, color=_DEVIATION, alpha=0.12, lw=0)
    for kind, label, colour in _PANEL_SERIES:
        times = np.array([rec.t_ms[e.frame] for e in rec.events_of(kind)], dtype=float) / 1000
        steps_t = np.concatenate(([span[0]], times, [span[1]]))
        steps_n = np.concatenate(([0], np.arange(1, len(times) + 1), [len(times)]))
        panel.step(
            steps_t, steps_n, where="post", color=colour, lw=1.8, label=f"{label} ({len(times)})"
        )
    handles, _labels = panel.get_legend_handles_labels()
    handles.append(
        plt.Rectangle((0, 0), 1, 1, color=_DEVIATION, alpha=0.12, label="a human deviates")
    )
    panel.legend(
        handles=handles, loc="lower left", bbox_to_anchor=(0, 1), fontsize=8, ncol=len(handles)
    )
    panel.set_xlim(*span)
    panel.set_ylim(bottom=0)
    panel.set_xlabel("sim time [s]")
    panel.set_ylabel("cumulative count")
    panel.grid(alpha=0.3)


def render_replay_gif(
    record: Record,
    layout: Layout,
    out: str | Path,
    *,
    fps: int = 10,
    speed: float = 10.0,
    max_frames: int = 400,
    t_from: float | None = None,
    t_to: float | None = None,
) -> Path:
    """Animate a run (or the window ``t_from`` .. ``t_to``) to the GIF ``out``; return its path.

    ``speed`` sim seconds pass per second of animation at ``fps`` frames per second; a run that
    would need more than ``max_frames`` frames plays faster instead. Each frame shows robots
    (black ring: carrying a rack, orange ring: safety stop) and workers (red ring: deviating,
    dashed line to their target) with short trails, a clock and the counts so far; encounters
    and collisions flash where they happen.
    """
    if fps <= 0 or speed <= 0 or max_frames < 1:
        raise ValueError("fps, speed and max_frames must be positive")
    rec = _nonempty(record, t_from, t_to)
    t = rec.t_ms
    step_ms = speed * 1000 / fps
    span_ms = float(t[-1] - t[0])
    n_frames = math.floor(span_ms / step_ms) + 1
    if n_frames > max_frames:  # too long for max_frames at this speed: play faster
        n_frames = max_frames
        step_ms = span_ms / max(1, n_frames - 1)
    rows = np.searchsorted(t, t[0] + np.arange(n_frames) * step_ms + 1e-6, "right") - 1
    map_w, map_h = _map_size(layout, max_width=10.0, min_width=7.0)
    fig = plt.figure(figsize=(map_w, map_h + 1.0), dpi=80, layout="constrained")
    ax = fig.add_subplot()
    draw_layout(ax, layout, faded=True)
    ax.set_xticks([])
    ax.set_yticks([])
    head = rec.header
    ax.set_title(
        f"{head.get('scenario', 'run')} (seed {head.get('seed', '?')})", fontsize=10, loc="left"
    )
    frames = _GifFrames(ax, rec, layout, step_ms, speed=step_ms * fps / 1000)
    fig.legend(handles=_gif_legend(), loc="outside lower center", ncol=4, fontsize=8)
    # Blitting: draw the static part once, then per frame restore it and draw the moving
    # artists only (they are "animated", so the full draw leaves them out).
    canvas = fig.canvas
    canvas.draw()
    fig.set_layout_engine("none")
    background = canvas.copy_from_bbox(fig.bbox)  # type: ignore[attr-defined]
    out = Path(out)
    writer = _CanvasGifWriter(fps=fps)
    with writer.saving(fig, str(out), dpi=fig.dpi):
        for row in np.clip(rows, 0, len(t) - 1):
            canvas.restore_region(background)  # type: ignore[attr-defined]
            for artist in frames.draw(int(row)):
                ax.draw_artist(artist)
            writer.grab_frame()
    plt.close(fig)
    return out


class _CanvasGifWriter(PillowWriter):
    """A PillowWriter taking each frame from the canvas as it was blitted.

    PillowWriter's own ``grab_frame`` saves (so redraws) the whole figure for every frame;
    this one copies the canvas buffer and quantises it to a palette image at once.
    """

    def grab_frame(self, **savefig_kwargs: Any) -> None:
        """Append the canvas as it is now to the frames written by ``finish``."""
        canvas = self.fig.canvas
        image = Image.frombuffer(
            "RGBA", canvas.get_width_height(), canvas.buffer_rgba(), "raw", "RGBA", 0, 1
        )
        self._frames.append(
            image.convert("RGB").quantize(colors=255, method=Image.Quantize.FASTOCTREE)
        )


class _GifFrames:
    """The moving artists of the GIF, redrawn for each frame (a cycle row of the record)."""

    def __init__(self, ax: Axes, rec: Record, layout: Layout, step_ms: float, speed: float) -> None:
        self.rec, self.speed = rec, speed
        self.trail = max(1, round(_TRAIL_S * 1000 / rec.period_ms))
        self.flash_ms = max(_FLASH_S * 1000, 2 * step_ms)
        self.robot_colours = np.array(_robot_colours(len(rec.robots.ids))).reshape(-1, 4)
        self.human_colours = np.array(
            [to_rgba(_human_colour(j)) for j in range(len(rec.humans.ids))]
        ).reshape(-1, 4)
        self.targets = {
            node.id: (node.x, node.y)
            for node in layout.nodes.values()
            if node.id in set(rec.humans.deviation_target[rec.humans.deviating].tolist())
        }
        self.encounters = _event_points(rec, "encounter")
        self.collisions = _event_points(rec, "collision")
        self.counted = {
            kind: np.array(sorted(e.frame for e in rec.events_of(kind)), dtype=np.int64)
            for kind, _label, _colour in _PANEL_SERIES
        }
        empty = np.empty((0, 2))
        self.robot_trails = LineCollection([], lw=1.2, alpha=0.55, animated=True)
        self.human_trails = LineCollection([], lw=2.8, alpha=0.7, animated=True)
        self.to_target = LineCollection(
            [], colors=_DEVIATION, lw=1.4, linestyles="--", animated=True
        )
        for lines in (self.robot_trails, self.human_trails, self.to_target):
            ax.add_collection(lines)
        self.robots = ax.scatter(*empty.T, s=45, animated=True)
        self.humans = ax.scatter(*empty.T, s=130, animated=True)
        self.target_marks = ax.scatter(
            *empty.T,
            marker="D",
            s=70,
            facecolors="none",
            edgecolors=_DEVIATION,
            lw=2,
            animated=True,
        )
        self.flash_encounters = ax.scatter(*empty.T, marker="*", edgecolors="black", animated=True)
        self.flash_collisions = ax.scatter(*empty.T, marker="X", edgecolors="white", animated=True)
        self.clock = ax.text(
            0.01,
            0.99,
            "",
            transform=ax.transAxes,
            ha="left",
            va="top",
            fontsize=9,
            family="monospace",
            animated=True,
            bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": "#888888", "alpha": 0.9},
        )

    def draw(self, row: int) -> list[Any]:
        """Update every artist to the state after cycle ``row``; returns them to be drawn."""
        rec = self.rec
        now = int(rec.t_ms[row])
        window = slice(max(0, row - self.trail), row + 1)
        robots, humans = rec.robots, rec.humans
        self.robot_trails.set_segments(_polylines(robots.xy[window]))
        self.robot_trails.set_color(self.robot_colours)
        self.human_trails.set_segments(_polylines(humans.xy[window]))
        self.human_trails.set_color(self.human_colours)

        r_xy = robots.xy[row]
        ok = ~np.isnan(r_xy).any(axis=1)
        stopped = robots.motion[row] == pb.MOTION_STATE_SAFETY_STOP
        loaded = robots.carried_rack[row] != ""
        edges = np.where(
            stopped[:, None],
            to_rgba(_ENCOUNTER),
            np.where(loaded[:, None], to_rgba("black"), to_rgba("white")),
        )
        self.robots.set_offsets(r_xy[ok])
        self.robots.set_facecolor(self.robot_colours[ok])
        self.robots.set_edgecolor(edges[ok])
        self.robots.set_linewidth(np.where((stopped | loaded)[ok], 2.0, 0.6))

        h_xy = humans.xy[row]
        ok = ~np.isnan(h_xy).any(axis=1)
        deviating = humans.deviating[row]
        self.humans.set_offsets(h_xy[ok])
        self.humans.set_facecolor(self.human_colours[ok])
        self.humans.set_edgecolor(
            np.where(deviating[ok, None], to_rgba(_DEVIATION), to_rgba("white"))
        )
        self.humans.set_linewidth(np.where(deviating[ok], 2.5, 1.0))
        pairs = [
            (h_xy[j], self.targets[target])
            for j, target in enumerate(humans.deviation_target[row])
            if deviating[j] and ok[j] and target in self.targets
        ]
        self.to_target.set_segments([np.array(p) for p in pairs])
        self.target_marks.set_offsets(np.array([p[1] for p in pairs]).reshape(-1, 2))

        self._flash(self.flash_encounters, *self.encounters, now, _ENCOUNTER, 260.0)
        self._flash(self.flash_collisions, *self.collisions, now, _COLLISION, 120.0)
        n = {kind: int(np.searchsorted(f, row, "right")) for kind, f in self.counted.items()}
        self.clock.set_text(
            f"t = {now / 1000:6.1f} s  (x{self.speed:g})\n"
            f"encounters {n['encounter']}  collisions {n['collision']}\n"
            f"deliveries: robots {n['rack_delivered']}, humans {n['human_task_done']}"
        )
        return [  # in drawing order
            self.robot_trails,
            self.human_trails,
            self.to_target,
            self.target_marks,
            self.robots,
            self.humans,
            self.flash_collisions,
            self.flash_encounters,
            self.clock,
        ]

    def _flash(
        self, artist: Any, xy: np.ndarray, t_ms: np.ndarray, now: int, colour: str, size: float
    ) -> None:
        """Show the events of the last ``flash_ms``: growing and fading with age."""
        age = (now - t_ms) / self.flash_ms
        live = (age >= 0) & (age < 1)
        colours = np.tile(to_rgba(colour), (int(live.sum()), 1))
        colours[:, 3] = 1 - 0.8 * age[live]
        artist.set_offsets(xy[live])
        artist.set_facecolor(colours)
        artist.set_sizes(size * (1 + 2 * age[live]))


def _polylines(xy: np.ndarray) -> list[np.ndarray]:
    """One polyline per column of a ``(L, N, 2)`` track window, NaN points left out."""
    lines = []
    for n in range(xy.shape[1]):
        line = xy[:, n]
        lines.append(line[~np.isnan(line).any(axis=1)])
    return lines


def _gif_legend() -> list[Line2D]:
    def dot(label: str, face: str, edge: str, marker: str = "o", ms: float = 8) -> Line2D:
        return Line2D([], [], ls="", marker=marker, ms=ms, mfc=face, mec=edge, mew=2, label=label)

    return [
        dot("robot", "#1f77b4", "white"),
        dot("robot carrying a rack", "#1f77b4", "black"),
        dot("robot in safety stop", "#1f77b4", _ENCOUNTER),
        dot("human", _human_colour(0), "white", ms=10),
        dot("human deviating", _human_colour(0), _DEVIATION, ms=10),
        dot("deviation target", "none", _DEVIATION, marker="D"),
        dot("encounter", _ENCOUNTER, "black", marker="*", ms=13),
        dot("collision", _COLLISION, "white", marker="X", ms=9),
    ]
