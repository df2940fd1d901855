"""The layout model: default layout counts, JSON round trip, helpers and every validation rule."""

from __future__ import annotations

import copy
import itertools
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common import layout as lm
from services.common.errors import AisleError
from services.common.layout import (
    DEFAULT_LAYOUT_PATH,
    FORMAT,
    Lane,
    Layout,
    LayoutError,
    Node,
    NodeKind,
    Rack,
    Station,
    default_layout,
    layout_from_dict,
    layout_to_dict,
    load_layout,
    random_skus,
    save_layout,
    validate,
)

_DEFAULT = default_layout()
_DEFAULT_DICT = layout_to_dict(_DEFAULT)


@pytest.fixture
def default() -> Layout:
    return _DEFAULT


def grid_layout(
    width: int, height: int, storage: frozenset[tuple[int, int]] = frozenset()
) -> Layout:
    """A small valid layout: a full 4-connected grid, racks on ``storage`` cells, humans on road.

    Node (0, 0) is the entry; row y = 0 must stay road so the human graph is connected.
    """
    kinds = {
        (x, y): NodeKind.STORAGE if (x, y) in storage else NodeKind.ROAD
        for y in range(height)
        for x in range(width)
    }
    kinds[0, 0] = NodeKind.ENTRY

    def nid(c: tuple[int, int]) -> str:
        return f"g{c[0]}_{c[1]}"

    cells = sorted(kinds, key=lambda c: (c[1], c[0]))
    pairs = [(c, (c[0] + dx, c[1] + dy)) for c in cells for dx, dy in ((1, 0), (0, 1))]
    pairs = [(a, b) for a, b in pairs if b in kinds]
    human = [c for c in cells if kinds[c] != NodeKind.STORAGE]
    human_set = set(human)
    stored = [c for c in cells if kinds[c] == NodeKind.STORAGE]
    return Layout(
        name=f"grid{width}x{height}",
        nodes={nid(c): Node(nid(c), float(c[0]), float(c[1]), kinds[c]) for c in cells},
        lanes=tuple(Lane(nid(a), nid(b)) for a, b in pairs),
        racks={f"R{i}": Rack(f"R{i}", nid(c), (f"SKU-{i:04d}",)) for i, c in enumerate(stored)},
        stations={},
        chargers=(),
        entries=(nid((0, 0)),),
        human_nodes=tuple(nid(c) for c in human),
        human_edges=tuple((nid(a), nid(b)) for a, b in pairs if {a, b} <= human_set),
        human_goals=(nid((width - 1, 0)),),
    )


@st.composite
def grid_layouts(draw: st.DrawFn) -> Layout:
    width = draw(st.integers(2, 6))
    height = draw(st.integers(1, 5))
    upper = [(x, y) for x in range(width) for y in range(1, height)]
    storage = draw(st.frozensets(st.sampled_from(upper), max_size=len(upper))) if upper else set()
    # storage only as runs from the top of a column, so the road cells stay connected via row 0
    storage = frozenset(
        (x, y) for x, y in storage if all((x, yy) in storage for yy in range(y, height))
    )
    return grid_layout(width, height, storage)


# --------------------------------------------------------------------------- default layout


def test_default_counts(default: Layout) -> None:
    hg = default.human_graph()
    assert 205 <= hg.number_of_nodes() <= 251
    assert 313 <= hg.number_of_edges() <= 383
    assert nx.is_connected(hg)
    assert nx.is_connected(default.robot_graph())
    assert len(default.chargers) >= 50
    assert 4 <= len(default.stations) <= 6
    assert all(4 <= len(s.queue) <= 5 for s in default.stations.values())
    assert len(default.entries) == 1
    storage = [n for n in default.nodes.values() if n.kind == NodeKind.STORAGE]
    assert len(default.racks) == len(storage)  # one rack per storage node
    assert {r.node for r in default.racks.values()} == {n.id for n in storage}


def test_default_human_goals_are_the_corners(default: Layout) -> None:
    assert len(default.human_goals) == 4
    goals = {(default.nodes[g].x, default.nodes[g].y) for g in default.human_goals}
    # the entry is a door in the south wall; the goals are the corners of the aisle grid
    entry = default.nodes[default.entries[0]]
    pos = default.positions()[[default.node_index[n] for n in default.human_nodes]]
    aisle = pos[pos[:, 1] > entry.y]
    (x0, y0), (x1, y1) = aisle.min(axis=0), aisle.max(axis=0)
    assert goals == {(x0, y0), (x1, y0), (x0, y1), (x1, y1)}


def test_default_human_graph_avoids_racks_and_stations(default: Layout) -> None:
    kinds = {default.nodes[n].kind for n in default.human_nodes}
    assert kinds == {NodeKind.ROAD, NodeKind.ENTRY}


def test_default_skus(default: Layout) -> None:
    counts = [len(r.skus) for r in default.racks.values()]
    assert min(counts) >= 3 and max(counts) <= 6
    index = default.sku_index()
    assert all(sku.startswith("SKU-") and len(sku) == 8 for sku in index)
    multi = sum(len(racks) > 1 for racks in index.values())
    assert multi > 0.8 * len(index)  # most SKUs are in more than one rack
    for sku, racks in index.items():
        assert all(sku in default.racks[r].skus for r in racks)


def test_default_is_deterministic(default: Layout) -> None:
    assert default_layout() == default


def test_shipped_default_file_equals_generator(default: Layout) -> None:
    assert load_layout("default") == default
    assert load_layout(DEFAULT_LAYOUT_PATH) == default
    assert DEFAULT_LAYOUT_PATH.read_text(encoding="utf-8") == lm._dumps(layout_to_dict(default))


def test_queues_are_chains_ending_at_the_station(default: Layout) -> None:
    for station in default.stations.values():
        chain = [*station.queue, station.node]
        for a, b in itertools.pairwise(chain):
            assert b in default.neighbors(a)
        # queue nodes only have lanes along the chain (plus the entry's access road)
        for i, q in enumerate(station.queue):
            others = set(default.neighbors(q)) - set(chain)
            assert len(others) == (1 if i == 0 else 0)


# --------------------------------------------------------------------------- helpers


def test_graph_helpers_agree(default: Layout) -> None:
    g = default.robot_graph()
    assert g.number_of_nodes() == len(default.nodes)
    assert g.number_of_edges() == len(default.lanes)
    for node_id in list(default.nodes)[::7]:
        assert set(default.neighbors(node_id)) == set(g.neighbors(node_id))
    for a, b, data in list(g.edges(data=True))[::11]:
        assert data["length"] == pytest.approx(default.lane_length(a, b))
        assert default.lane_length(a, b) == default.lane_length(b, a) == pytest.approx(1.0)
    h = default.human_graph()
    for node_id in default.human_nodes[::5]:
        assert set(default.human_neighbors(node_id)) == set(h.neighbors(node_id))
    with pytest.raises(KeyError):
        default.lane_length(default.human_goals[0], default.human_goals[1])


def test_graphs_are_fresh_copies(default: Layout) -> None:
    g = default.robot_graph()
    g.remove_node(next(iter(default.nodes)))
    assert default.robot_graph().number_of_nodes() == len(default.nodes)


def test_positions_and_index(default: Layout) -> None:
    pos = default.positions()
    assert pos.shape == (len(default.nodes), 2)
    assert not pos.flags.writeable
    for node_id, i in list(default.node_index.items())[::13]:
        assert tuple(pos[i]) == (default.nodes[node_id].x, default.nodes[node_id].y)
    assert list(default.node_index) == list(default.nodes)


@settings(max_examples=60, deadline=None)
@given(st.floats(-5, 35), st.floats(-5, 25))
def test_nearest_node_matches_brute_force(x: float, y: float) -> None:
    layout = _DEFAULT
    for graph, ids in (("robot", list(layout.nodes)), ("human", list(layout.human_nodes))):
        best = min(ids, key=lambda n: math.dist((x, y), (layout.nodes[n].x, layout.nodes[n].y)))
        got = layout.nearest_node(x, y, graph=graph)
        assert math.dist((x, y), (layout.nodes[got].x, layout.nodes[got].y)) == pytest.approx(
            math.dist((x, y), (layout.nodes[best].x, layout.nodes[best].y))
        )
        if graph == "human":
            assert got in layout.human_nodes


def test_nearest_node_rejects_unknown_graph(default: Layout) -> None:
    with pytest.raises(ValueError, match="robot"):
        default.nearest_node(0, 0, graph="forklift")  # type: ignore[arg-type]


def test_summary(default: Layout) -> None:
    s = default.summary()
    assert s["nodes"] == len(default.nodes) and s["human_edges"] == len(default.human_edges)
    assert s["skus"] == len(default.sku_index())


def test_random_skus_cover_every_sku() -> None:
    sets = random_skus(50, n_skus=40, seed=3)
    assert len(sets) == 50
    assert all(3 <= len(s) <= 6 and len(set(s)) == len(s) for s in sets)
    assert {sku for s in sets for sku in s} == {f"SKU-{i:04d}" for i in range(40)}
    assert random_skus(50, n_skus=40, seed=3) == sets
    assert len(random_skus(3, n_skus=2)[0]) == 2  # fewer SKUs than a rack wants
    with pytest.raises(ValueError, match="n_skus"):
        random_skus(5, n_skus=6)


# --------------------------------------------------------------------------- round trips


def test_round_trip_default(default: Layout, tmp_path: Path) -> None:
    assert layout_from_dict(layout_to_dict(default)) == default
    path = save_layout(default, tmp_path / "copy.json")
    assert load_layout(path) == default
    assert load_layout(str(path)) == default


@settings(max_examples=40, deadline=None)
@given(grid_layouts())
def test_round_trip_random_grids(layout: Layout) -> None:
    validate(layout)
    data = layout_to_dict(layout)
    assert layout_from_dict(data) == layout
    assert layout_from_dict(json.loads(json.dumps(data))) == layout


def test_optional_sections_default() -> None:
    data = layout_to_dict(grid_layout(3, 1))
    for key in ("safety", "robot", "human", "racks", "stations", "chargers"):
        data.pop(key)
    layout = layout_from_dict(data)
    assert layout.safety == lm.SafetyRadii(1.0, 2.0, 3.0)
    assert layout.robot == lm.RobotLimits(1.5, 0.5, 0.5, 3.0, 0.35)
    assert layout.human == lm.HumanLimits(0.8, 1.4)


def test_cli_writes_and_checks(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "d.json"
    assert lm.main(["--write-default", "--out", str(out)]) == 0
    assert load_layout(out) == _DEFAULT
    assert lm.main([str(out)]) == 0
    bad = tmp_path / "bad.json"
    bad.write_text("{}", encoding="utf-8")
    assert lm.main([str(bad)]) == 1
    assert "missing field 'format'" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        lm.main(["--help"])
    assert lm.main([]) == 2


# --------------------------------------------------------------------------- validation


def _data() -> dict[str, Any]:
    return copy.deepcopy(_DEFAULT_DICT)


def _node(data: dict[str, Any], kind: str) -> dict[str, Any]:
    return next(n for n in data["nodes"] if n["kind"] == kind)


def _set(path: tuple[Any, ...], value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(data: dict[str, Any]) -> None:
        target = data
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value

    return edit


def _road_under_rack(data: dict[str, Any]) -> None:
    rack = data["racks"][11]
    road = _node(data, "road")
    rack["node"] = road["id"]


def _two_racks_one_node(data: dict[str, Any]) -> None:
    data["racks"][1]["node"] = data["racks"][0]["node"]


def _disconnect(data: dict[str, Any]) -> None:
    charger = data["chargers"][0]
    data["lanes"] = [lane for lane in data["lanes"] if charger not in lane]


def _cut_human_graph(data: dict[str, Any]) -> None:
    goal = data["human_goals"][0]
    data["human_edges"] = [e for e in data["human_edges"] if goal not in e]


def _break_queue(data: dict[str, Any]) -> None:
    queue = data["stations"][0]["queue"]
    queue[1], queue[2] = queue[2], queue[1]


def _queue_far_from_station(data: dict[str, Any]) -> None:
    removed = data["stations"][0]["queue"].pop()  # the node next to the station becomes road
    next(n for n in data["nodes"] if n["id"] == removed)["kind"] = "road"


def _duplicate_node(data: dict[str, Any]) -> None:
    data["nodes"].append(dict(data["nodes"][0]))


def _duplicate_rack(data: dict[str, Any]) -> None:
    data["racks"].append(dict(data["racks"][0]))


def _duplicate_station(data: dict[str, Any]) -> None:
    data["stations"].append(copy.deepcopy(data["stations"][0]))


def _duplicate_lane(data: dict[str, Any]) -> None:
    a, b = data["lanes"][0]
    data["lanes"].append([b, a])


def _goal_outside_human_graph(data: dict[str, Any]) -> None:
    data["human_goals"][2] = data["racks"][0]["node"]


def _human_on_rack(data: dict[str, Any]) -> None:
    data["human_nodes"].append(data["racks"][0]["node"])


def _same_position(data: dict[str, Any]) -> None:
    data["nodes"][1]["x"], data["nodes"][1]["y"] = data["nodes"][0]["x"], data["nodes"][0]["y"]


def _unlisted_charger(data: dict[str, Any]) -> None:
    data["chargers"].pop()


def _station_kind_unused(data: dict[str, Any]) -> None:
    data["stations"].pop()


def _queue_shared(data: dict[str, Any]) -> None:
    data["stations"][1]["queue"][0] = data["stations"][0]["queue"][0]


CASES: list[tuple[str, Callable[[dict[str, Any]], None], str]] = [
    ("unknown lane node", _set(("lanes", 0, 1), "zz"), "lane 'n6_0'->'zz': unknown node 'zz'"),
    ("self lane", _set(("lanes", 0, 1), "n6_0"), "lane 'n6_0'->'n6_0': a lane must join"),
    ("duplicate lane", _duplicate_lane, "duplicate lane"),
    (
        "rack on road",
        _road_under_rack,
        "rack 'R012' sits on node 'n6_1' of kind 'road'; racks must start on 'storage' nodes",
    ),
    ("rack unknown node", _set(("racks", 0, "node"), "nowhere"), "rack 'R001': unknown node"),
    ("two racks one node", _two_racks_one_node, "racks 'R001' and 'R002' both start on node"),
    ("bad sku", _set(("racks", 0, "skus"), ["SKU 1"]), "rack 'R001': invalid SKU id 'SKU 1'"),
    ("sku twice", _set(("racks", 0, "skus"), ["A", "A"]), "rack 'R001': lists an SKU twice"),
    ("robot graph", _disconnect, "robot graph is disconnected: 2 components; node 'n"),
    ("human graph", _cut_human_graph, "human graph is disconnected: 2 components"),
    ("queue chain", _break_queue, "station 'P1': queue nodes 'n4_5' and 'n2_5' are not joined"),
    (
        "queue end",
        _queue_far_from_station,
        "station 'P1': last queue node 'n2_5' is not adjacent to station node 'n0_5'",
    ),
    ("duplicate node", _duplicate_node, "nodes[565]: duplicate node id 'n6_0'"),
    ("duplicate rack", _duplicate_rack, "racks[144]: duplicate rack id 'R001'"),
    ("duplicate station", _duplicate_station, "stations[5]: duplicate station id 'P1'"),
    ("goal", _goal_outside_human_graph, "human goal 'n7_4' is not in the human graph"),
    ("human on rack", _human_on_rack, "human node 'n7_4' has kind 'storage'"),
    ("entry", _set(("entries",), ["n0_5"]), "entry 'n0_5' has kind 'station', expected 'entry'"),
    ("charger kind", _set(("chargers", 0), "n6_1"), "charger 'n6_1' has kind 'road'"),
    ("unlisted charger", _unlisted_charger, "has kind 'charger' but is not listed as a charger"),
    ("charger twice", _set(("chargers", 1), "n6_0"), "charger 'n6_0' is listed twice"),
    ("station node", _set(("stations", 0, "node"), "n6_1"), "station 'P1': node 'n6_1' has kind"),
    ("station unused", _station_kind_unused, "node 'n0_13' has kind 'station' but no station"),
    ("queue shared", _queue_shared, "queue node 'n4_5' is in the queues of stations 'P1' and 'P2'"),
    ("queue kind", _set(("stations", 0, "queue", 0), "n6_1"), "queue node 'n6_1' has kind 'road'"),
    (
        "pick time",
        _set(("stations", 0, "pick_time_s"), 0.0),
        "'P1': pick_time_s must be a positive",
    ),
    ("same position", _same_position, "nodes 'n6_0' and 'n7_0' share position (6.0, 0.0)"),
    ("bad node id", _set(("nodes", 0, "id"), "a/b"), "node 'a/b': ids may only hold"),
    ("radius order", _set(("safety", "region2"), 0.5), "region1 < region2 < region3"),
    ("radius sign", _set(("safety", "region1"), -1.0), "safety: radii must be positive"),
    ("robot speed", _set(("robot", "max_speed"), 0.0), "robot.max_speed must be a positive"),
    ("robot radius", _set(("robot", "radius"), -0.1), "robot.radius must be a positive"),
    ("lift time", _set(("robot", "lift_time_s"), -1.0), "robot.lift_time_s must be a non-neg"),
    ("human speed", _set(("human", "min_speed"), 0.0), "human.min_speed must be a positive"),
    ("human order", _set(("human", "min_speed"), 2.0), "human.min_speed 2.0 exceeds"),
    ("human edge", _set(("human_edges", 0, 1), "n0_5"), "node 'n0_5' is not a human node"),
    ("format", _set(("format",), "aisle-layout/2"), "unsupported format 'aisle-layout/2'"),
    ("missing", lambda d: d["nodes"][3].pop("kind"), "nodes[3]: missing field 'kind'"),
    ("kind", _set(("nodes", 3, "kind"), "lift"), "nodes[3] ('n9_0'): unknown kind 'lift'"),
    ("unknown field", _set(("lane",), []), "layout: unknown field 'lane'"),
    ("x type", _set(("nodes", 0, "x"), "1"), "nodes[0].x: expected a finite number"),
    ("nan", _set(("nodes", 0, "y"), float("nan")), "nodes[0].y: expected a finite number"),
    ("bool", _set(("nodes", 0, "y"), True), "nodes[0].y: expected a finite number"),
    ("lane shape", _set(("lanes", 2), ["a"]), "lanes[2]: expected a pair of node ids"),
    ("list type", _set(("racks",), {}), "racks: expected a list"),
    ("str list", _set(("entries",), "n16_0"), "entries: expected a list of strings"),
    ("str item", _set(("human_goals", 0), 7), "human_goals[0]: expected a string"),
    ("object", _set(("racks", 0), ["R1"]), "racks[0]: expected an object"),
    ("param field", _set(("robot", "top_speed"), 2.0), "robot: unknown field 'top_speed'"),
    ("name", _set(("name",), ""), "layout name must be a non-empty string"),
]


@pytest.mark.parametrize(("edit", "message"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_validation_errors(edit: Callable[[dict[str, Any]], None], message: str) -> None:
    data = _data()
    edit(data)
    with pytest.raises(LayoutError) as info:
        layout_from_dict(data)
    assert message in str(info.value)


def test_layout_error_is_an_aisle_value_error() -> None:
    assert issubclass(LayoutError, AisleError) and issubclass(LayoutError, ValueError)


def test_many_problems_are_capped() -> None:
    data = _data()
    for rack in data["racks"][:30]:
        rack["node"] = "nowhere"
    with pytest.raises(LayoutError) as info:
        layout_from_dict(data)
    lines = str(info.value).splitlines()
    assert len(lines) == 21 and lines[-1] == "... and 10 more problems"


def test_validate_checks_object_fields() -> None:
    layout = grid_layout(3, 2)
    node = next(iter(layout.nodes.values()))
    broken = Layout(
        **{
            **{f: getattr(layout, f) for f in layout.__dataclass_fields__},
            "nodes": {"other": node, **dict(list(layout.nodes.items())[1:])},
        }
    )
    with pytest.raises(LayoutError, match="node 'other': its id field is 'g0_0'"):
        validate(broken)
    racks = {"X": Rack("Y", "g0_1", ())}
    kinds = {**layout.nodes, "g0_1": Node("g0_1", 0.0, 1.0, NodeKind.STORAGE)}
    with pytest.raises(LayoutError, match="rack 'X': its id field is 'Y'"):
        validate(_replace(layout, racks=racks, nodes=kinds))
    stations = {"S": Station("T", "g0_1", (), 5.0)}
    with pytest.raises(LayoutError, match="station 'S': its id field is 'T'"):
        validate(_replace(layout, stations=stations))


def test_empty_queue_is_valid() -> None:
    layout = grid_layout(3, 2)
    nodes = {**layout.nodes, "g2_1": Node("g2_1", 2.0, 1.0, NodeKind.STATION)}
    human = tuple(n for n in layout.human_nodes if n != "g2_1")
    edges = tuple(e for e in layout.human_edges if "g2_1" not in e)
    validate(
        _replace(
            layout,
            nodes=nodes,
            stations={"P": Station("P", "g2_1", (), 5.0)},
            human_nodes=human,
            human_edges=edges,
        )
    )


def _replace(layout: Layout, **changes: Any) -> Layout:
    fields = {f: getattr(layout, f) for f in layout.__dataclass_fields__}
    return Layout(**{**fields, **changes})


# --------------------------------------------------------------------------- files


def test_bad_json_names_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text('{\n  "format": "aisle-layout/1",\n  "name": "x",\n  oops\n}\n')
    with pytest.raises(LayoutError, match=r"broken\.json:4:3: invalid JSON"):
        load_layout(path)


def test_invalid_file_names_file(tmp_path: Path) -> None:
    data = _data()
    data["lanes"][0][1] = "zz"
    path = tmp_path / "bad_lane.json"
    path.write_text(json.dumps(data))
    with pytest.raises(LayoutError, match=r"bad_lane\.json: lane 'n6_0'->'zz': unknown node"):
        load_layout(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(LayoutError, match=r"nope\.json: cannot read layout file"):
        load_layout(tmp_path / "nope.json")
    with pytest.raises(LayoutError, match="no_such_layout: cannot read"):
        load_layout("no_such_layout")


def test_save_refuses_invalid_layouts(tmp_path: Path) -> None:
    layout = grid_layout(2, 1)
    broken = _replace(layout, human_goals=("nowhere",))
    with pytest.raises(LayoutError, match="human goal 'nowhere'"):
        save_layout(broken, tmp_path / "x.json")
    assert not (tmp_path / "x.json").exists()


def test_format_constant_in_files() -> None:
    assert json.loads(DEFAULT_LAYOUT_PATH.read_text())["format"] == FORMAT == "aisle-layout/1"


def test_positions_empty_human_graph_nearest() -> None:
    layout = grid_layout(2, 1)
    empty = _replace(layout, human_nodes=(), human_edges=(), human_goals=(), entries=())
    nodes = {k: Node(k, v.x, v.y, NodeKind.ROAD) for k, v in empty.nodes.items()}
    empty = _replace(empty, nodes=nodes)
    validate(empty)
    with pytest.raises(LayoutError, match="human graph has no nodes"):
        empty.nearest_node(0.0, 0.0, graph="human")
    assert empty.nearest_node(0.9, 0.0) == "g1_0"
    assert np.array_equal(empty.positions(), [[0.0, 0.0], [1.0, 0.0]])


def test_documented_example_is_valid() -> None:
    doc = Path(__file__).resolve().parents[2] / "docs" / "layout-format.md"
    text = doc.read_text(encoding="utf-8")
    example = text.split("```json\n", 1)[1].split("```", 1)[0]
    layout = layout_from_dict(json.loads(example))
    assert layout.summary()["nodes"] == 7
    assert layout.stations["P1"].queue == ("q1",)
    assert layout.lane_length("a", "in") == 1.0
