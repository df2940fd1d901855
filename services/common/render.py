"""Draw a :class:`~services.common.layout.Layout` to a PNG for people to read.

Racks, stations, queues, chargers, entries and human goals are drawn as squares one grid cell
wide; robot lanes as thin grey lines; the human walkable graph as green lines over them. The
figure and marker sizes follow the map size, so a 500 x 140 imported map still renders in a
few seconds (all nodes and edges of a kind go into one collection).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from services.common.layout import Layout, NodeKind

_INCH_PER_CELL = 0.36  # for small maps
_MAX_WIDTH_IN = 48.0
_MIN_WIDTH_IN = 9.0
_DPI = 100
_LABEL_LIMIT = 40  # label stations and goals only when there are at most this many

# kind or role -> (label, face colour, edge colour, size in cells, zorder)
_STYLE = {
    "rack": ("rack (storage node)", "#a0785a", "#6b4a32", 0.8, 3),
    "storage": ("empty storage node", "#f3e9df", "#a0785a", 0.8, 3),
    NodeKind.STATION: ("picking station", "#d62728", "#7f1414", 0.95, 4),
    NodeKind.QUEUE: ("station queue", "#ff9f40", "#b35900", 0.75, 4),
    NodeKind.CHARGER: ("charger", "#1f77b4", "#0d3a5c", 0.75, 4),
    NodeKind.ENTRY: ("human entry", "#9467bd", "#4b2b69", 0.95, 6),
    "goal": ("human goal", "#40e0d0", "#0e6f66", 0.95, 5),
}


def render_layout(layout: Layout, out_png: str | Path, title: str | None = None) -> Path:
    """Render ``layout`` to the PNG file ``out_png`` and return its path.

    The title defaults to the layout name and its main counts. Coordinates are in metres with
    equal aspect; the legend sits below the map.
    """
    out = Path(out_png)
    pos = layout.positions()
    index = layout.node_index
    cell = _cell_size(layout)
    lo = pos.min(axis=0) - cell if len(pos) else np.zeros(2)
    hi = pos.max(axis=0) + cell if len(pos) else np.ones(2)
    span = hi - lo
    width_in = float(np.clip(span[0] / cell * _INCH_PER_CELL, _MIN_WIDTH_IN, _MAX_WIDTH_IN))
    font = float(np.clip(width_in * 0.45, 9, 22))
    margins_in = 0.17 * font  # title, axis labels and the legend below the map
    fig, ax = plt.subplots(
        figsize=(width_in, width_in * span[1] / span[0] + margins_in),
        dpi=_DPI,
        layout="constrained",
    )
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    sized: list[tuple[object, float]] = []  # (artist, size in cells), sized once laid out

    def segments(pairs: list[tuple[str, str]]) -> np.ndarray:
        rows = np.array([(index[a], index[b]) for a, b in pairs], dtype=np.intp).reshape(-1, 2)
        return pos[rows]

    lanes = LineCollection(
        segments([(lane.a, lane.b) for lane in layout.lanes]), colors="#b8b8b8", zorder=1
    )
    human = LineCollection(
        segments(list(layout.human_edges)), colors="#2ca02c", alpha=0.75, zorder=2
    )
    ax.add_collection(lanes)
    ax.add_collection(human)
    sized += [(lanes, 0.06), (human, 0.14)]
    handles: list[Line2D] = [
        Line2D([], [], color="#b8b8b8", lw=1.5, label="robot lane"),
        Line2D([], [], color="#2ca02c", lw=2.5, label="human walkable edge"),
    ]
    road = [index[n.id] for n in layout.nodes.values() if n.kind == NodeKind.ROAD]
    sized.append((ax.scatter(*pos[road].T, c="#8a8a8a", linewidths=0, zorder=2), 0.18))
    handles.append(_handle("road node", "#8a8a8a", "#8a8a8a", "o", 5))

    with_rack = {rack.node for rack in layout.racks.values()}
    storage = [n.id for n in layout.nodes.values() if n.kind == NodeKind.STORAGE]
    groups: dict[object, list[str]] = {
        "rack": [n for n in storage if n in with_rack],
        "storage": [n for n in storage if n not in with_rack],
        NodeKind.QUEUE: [q for st in layout.stations.values() for q in st.queue],
        NodeKind.STATION: [st.node for st in layout.stations.values()],
        NodeKind.CHARGER: list(layout.chargers),
        NodeKind.ENTRY: list(layout.entries),
        "goal": list(layout.human_goals),
    }
    for key, ids in groups.items():
        if not ids:
            continue
        label, face, edge, size, z = _STYLE[key]
        xy = pos[[index[n] for n in ids]]
        sized.append((ax.scatter(*xy.T, marker="s", c=face, edgecolors=edge, zorder=z), size))
        handles.append(_handle(f"{label} ({len(ids)})", face, edge, "s", 10))

    counts = layout.summary()
    ax.set_title(
        title
        or (
            f"{layout.name}: {counts['nodes']} nodes, {counts['lanes']} lanes, "
            f"{counts['racks']} racks, {counts['stations']} stations, "
            f"{counts['chargers']} chargers; human graph {counts['human_nodes']} nodes, "
            f"{counts['human_edges']} edges"
        ),
        fontsize=font + 2,
    )
    ax.set_xlabel("x [m]", fontsize=font)
    ax.set_ylabel("y [m]", fontsize=font)
    ax.tick_params(labelsize=font - 1)
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncol=min(len(handles), 5),
        fontsize=font,
        markerscale=font / 9,
    )
    fig.canvas.draw()  # lays the figure out, so a cell's size in points is known
    cell_pt = ax.get_window_extent().width / span[0] * cell * 72 / _DPI
    for artist, size in sized:
        if isinstance(artist, LineCollection):
            artist.set_linewidth(max(0.2, size * cell_pt))
        else:
            artist.set_sizes([(size * cell_pt) ** 2])
            artist.set_linewidth(max(0.2, 0.05 * cell_pt))
    _label_points(ax, layout, cell_pt)
    fig.savefig(out, dpi=_DPI)
    plt.close(fig)
    return out


def _handle(label: str, face: str, edge: str, marker: str, size: float) -> Line2D:
    return Line2D(
        [], [], ls="", marker=marker, ms=size, mfc=face, mec=edge, label=label, color=face
    )


def _cell_size(layout: Layout) -> float:
    """Median lane length: the grid pitch of a grid layout (1.0 without lanes)."""
    if not layout.lanes:
        return 1.0
    lengths = [layout.lane_length(lane.a, lane.b) for lane in layout.lanes[:2000]]
    return float(np.median(lengths))


def _label_points(ax: plt.Axes, layout: Layout, cell_pt: float) -> None:
    """Name stations, entries and goals when there are few of them."""
    named = [(st.id, st.node) for st in layout.stations.values()]
    named += [("entry", e) for e in layout.entries]
    named += [(f"goal {i + 1}", g) for i, g in enumerate(layout.human_goals)]
    if len(named) > _LABEL_LIMIT:
        return
    fontsize = float(np.clip(0.45 * cell_pt, 7, 10))
    for text, node_id in named:
        node = layout.nodes[node_id]
        ax.annotate(
            text,
            (node.x, node.y),
            xytext=(0, 0.6 * cell_pt),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=fontsize,
            zorder=7,
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
        )


def draw_layout(ax: plt.Axes, layout: Layout, *, faded: bool = False) -> list[Line2D]:
    """Draw ``layout`` onto ``ax`` as the background of another plot; return legend handles.

    Unlike :func:`render_layout`, the squares of racks, stations and other special nodes are
    sized in data units (one grid cell), so they scale with whatever figure ``ax`` lives in;
    road nodes are left out. ``faded`` lightens everything so that what is drawn on top (robot
    and human trajectories) stands out. Sets equal aspect and limits one cell beyond the nodes.
    """
    pos = layout.positions()
    index = layout.node_index
    cell = _cell_size(layout)
    alpha = 0.4 if faded else 1.0
    if len(pos):
        lo, hi = pos.min(axis=0) - cell, pos.max(axis=0) + cell
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")

    def segments(pairs: list[tuple[str, str]]) -> np.ndarray:
        rows = np.array([(index[a], index[b]) for a, b in pairs], dtype=np.intp).reshape(-1, 2)
        return pos[rows]

    lane_lw, human_lw = 0.5, 2.0
    ax.add_collection(
        LineCollection(
            segments([(lane.a, lane.b) for lane in layout.lanes]),
            colors="#b8b8b8",
            linewidths=lane_lw,
            alpha=alpha,
            zorder=1,
        )
    )
    ax.add_collection(
        LineCollection(
            segments(list(layout.human_edges)),
            colors="#2ca02c",
            linewidths=human_lw,
            alpha=0.6 * alpha,
            zorder=1,
        )
    )
    handles = [
        Line2D([], [], color="#b8b8b8", lw=1.5, alpha=alpha, label="robot lane"),
        Line2D([], [], color="#2ca02c", lw=human_lw, alpha=0.6 * alpha, label="human walkway"),
    ]
    with_rack = {rack.node for rack in layout.racks.values()}
    storage = [n.id for n in layout.nodes.values() if n.kind == NodeKind.STORAGE]
    groups: dict[object, list[str]] = {
        "rack": [n for n in storage if n in with_rack],
        "storage": [n for n in storage if n not in with_rack],
        NodeKind.QUEUE: [q for st in layout.stations.values() for q in st.queue],
        NodeKind.STATION: [st.node for st in layout.stations.values()],
        NodeKind.CHARGER: list(layout.chargers),
        NodeKind.ENTRY: list(layout.entries),
        "goal": list(layout.human_goals),
    }
    for key, ids in groups.items():
        if not ids:
            continue
        label, face, edge, size, _z = _STYLE[key]
        side = size * cell
        squares = [
            Rectangle((x - side / 2, y - side / 2), side, side)
            for x, y in pos[[index[n] for n in ids]]
        ]
        ax.add_collection(
            PatchCollection(
                squares, facecolors=face, edgecolors=edge, linewidths=0.4, alpha=alpha, zorder=1
            )
        )
        handle = _handle(f"{label} ({len(ids)})", face, edge, "s", 8)
        handle.set_alpha(alpha)
        handles.append(handle)
    if len(layout.stations) <= _LABEL_LIMIT:
        for station in layout.stations.values():
            node = layout.nodes[station.node]
            ax.text(
                node.x,
                node.y,
                station.id,
                ha="center",
                va="center",
                fontsize=6,
                fontweight="bold",
                color="#5a0f0f",
                zorder=1,
            )
    return handles
