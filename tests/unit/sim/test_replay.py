"""Records of runs: loading (and rejecting malformed ones), windows, PNG and GIF replays."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import matplotlib.pyplot as plt
import networkx as nx
import numpy as np
import pytest
from matplotlib.image import imread
from PIL import Image

from services.cli import main
from services.common.errors import AisleError
from services.common.kinematics import timed_plan
from services.common.layout import Layout, load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.sim.replay import (
    Record,
    RecordError,
    load_record,
    render_replay_gif,
    render_replay_png,
)
from services.sim.scenario import AssignmentSpec, DeviationSpec, HumanSpec, generate_scenario
from services.sim.service import Recorder
from services.sim.world import SimConfig, World
from tests.unit.sim.corridor import corridor, scenario

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def record_corridor(path: Path) -> tuple[Path, World]:
    """20 s on the corridor: r1 drives a0 -> a7 under worker h1, who deviates to h9 at 2 s."""
    layout = corridor(human_y=0.5)
    worker = HumanSpec("h1", "h0", (AssignmentSpec("a1", "maintenance", "h5", 3.0),))
    world = World(
        layout,
        scenario(
            robots={"r1": "a0", "r2": "a9"},
            humans=(worker,),
            deviations=(DeviationSpec("h1", 2.0, ("h9",), linger_s=2.0),),
        ),
        SimConfig(late_stop_ms=0),  # no fleet replans r1 after the worker held it up
    )
    recorder = Recorder(path, world, world.scenario, "lockstep")
    world.apply_plan(
        timed_plan(layout, [f"a{i}" for i in range(8)], 0, robot_id="r1", plan_id="p1")
    )
    world.apply_plan(timed_plan(layout, ["a9", "a8"], 0, robot_id="r2", plan_id="p2"))
    while world.t_ms < 20_000:
        recorder.cycle(world.step().events)
    recorder.close()
    return path, world


def record_default(path: Path, seconds: float = 30.0) -> Path:
    """A short run on the default layout: robots drive to random nodes, both workers deviate."""
    layout = load_layout("default")
    sw, se, _nw, ne = layout.human_goals
    generated = generate_scenario(layout, 5, robots=6, humans=2, duration_s=seconds)
    deviations = (
        DeviationSpec("h1", 1.0, (sw,), linger_s=2.0),
        DeviationSpec("h2", 3.0, (se, ne), change_after_s=3.0, linger_s=1.0),
    )
    world = World(layout, replace(generated, deviations=deviations))
    recorder = Recorder(path, world, world.scenario, "lockstep")
    graph, nodes = layout.robot_graph(), sorted(layout.nodes)
    rng = np.random.default_rng(1)
    plans = 0
    while world.t_ms < seconds * 1000:
        for robot in world.robots.values():
            if world.t_ms % 1000 == 0 and robot.motion == pb.MOTION_STATE_STOPPED:
                path_nodes = nx.shortest_path(graph, robot.resource, str(rng.choice(nodes)))
                if len(path_nodes) > 1:
                    plans += 1
                    plan = timed_plan(
                        layout, path_nodes, world.t_ms, robot_id=robot.id, plan_id=f"p{plans}"
                    )
                    world.apply_plan(plan)
        recorder.cycle(world.step().events)
    recorder.close()
    return path


@pytest.fixture(scope="module")
def corridor_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, World]:
    return record_corridor(tmp_path_factory.mktemp("corridor") / "run.jsonl")


@pytest.fixture(scope="module")
def default_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record_default(tmp_path_factory.mktemp("default") / "run.jsonl")


# ----------------------------------------------------------------------------- loading


def test_load_record_gives_tracks_events_and_counters(corridor_run: tuple[Path, World]) -> None:
    path, world = corridor_run
    record = load_record(path)
    assert record.header["layout"] == "corridor"
    assert record.robots.ids == ("r1", "r2")
    assert record.humans.ids == ("h1",)
    t = record.t_ms
    assert len(t) == 200 and t[0] == 100 and t[-1] == 20_000
    assert np.all(np.diff(t) == 100)
    assert record.duration_s == 20.0
    assert record.robots.xy.shape == (200, 2, 2)
    assert record.humans.xy.shape == (200, 1, 2)
    r1 = record.robots.xy[:, 0]
    assert r1[0, 0] < 0.5 and r1[-1, 0] == pytest.approx(7.0)  # r1 drove a0 -> a7
    assert np.all(r1[:, 1] == 0.0)
    assert pb.MOTION_STATE_MOVING in record.robots.motion[:, 0]
    assert record.robots.resource[-1, 0] == "a7"
    assert record.robots.plan_id[0, 0] == "p1"
    deviating = record.humans.deviating[:, 0]
    assert deviating.any() and not deviating.all()
    assert set(record.humans.deviation_target[deviating, 0]) == {"h9"}
    assert set(record.humans.deviation_target[~deviating, 0]) == {""}
    assert record.humans.xy[deviating, 0, 0].max() > 8.5  # walked (almost) to h9
    encounters = record.events_of("encounter")
    assert encounters and encounters[0].data["robot_id"] == "r1"
    assert encounters[0].data["human_id"] == "h1"
    for event in record.events:  # each event sits in the cycle that produced it
        assert record.t_ms[event.frame] == event.sim_ms + record.period_ms
    assert [e.seq for e in record.events] == list(range(1, len(record.events) + 1))
    assert record.counters == world.counter_values()
    assert record.counters["encounters"] == len(encounters)


def test_summary_names_the_run_and_its_counters(corridor_run: tuple[Path, World]) -> None:
    text = load_record(corridor_run[0]).summary()
    assert "corridor-test" in text and "20 s" in text and "200 cycles" in text
    assert "encounters" in text and "deviations: 1 " in text


def test_between_selects_a_window(corridor_run: tuple[Path, World]) -> None:
    record = load_record(corridor_run[0])
    window = record.between(5.0, 10.0)
    assert window.t_ms[0] == 5000 and window.t_ms[-1] == 10_000
    assert window.robots.xy.shape == (51, 2, 2)
    assert all(5000 <= window.t_ms[e.frame] <= 10_000 for e in window.events)
    assert record.between(t_to_s=1.0).t_ms[-1] == 1000
    assert record.between() is record
    with pytest.raises(RecordError, match="no cycle from 30 s"):
        record.between(30.0)


def test_a_record_without_end_line_loads_without_counters(
    corridor_run: tuple[Path, World], tmp_path: Path
) -> None:
    lines = corridor_run[0].read_text().splitlines()
    cut = tmp_path / "cut.jsonl"
    cut.write_text("\n".join(lines[:50]) + "\n\n")
    record = load_record(cut)
    assert record.counters is None and len(record.t_ms) == 49
    assert "cut off" in record.summary()


def _mutate(lines: list[str], lineno: int, change: object) -> list[str]:
    """``lines`` with line ``lineno`` (1-based) replaced by ``change(data)`` or a string."""
    out = list(lines)
    if isinstance(change, str):
        out[lineno - 1] = change
    else:
        data = json.loads(out[lineno - 1])
        change(data)  # type: ignore[operator]
        out[lineno - 1] = json.dumps(data)
    return out


def _set(path: tuple[object, ...], value: object):  # -> a mutation for _mutate
    def change(data: dict) -> None:
        target = data
        for key in path[:-1]:
            target = target[key]  # type: ignore[index]
        target[path[-1]] = value  # type: ignore[index]

    return change


@pytest.mark.parametrize(
    ("lineno", "change", "message"),
    [
        (3, '{"kind": "cycle", "t": 300,', "invalid JSON"),
        (2, "[1, 2, 3]", "expected a JSON object"),
        (1, _set(("kind",), "cycle"), "first line must be the header"),
        (1, _set(("robots",), "r1"), "'robots' must be a list of ids"),
        (4, _set(("kind",), "frame"), "unknown line kind 'frame'"),
        (3, _set(("t",), 50), "t = 50 does not follow t = 100"),
        (3, _set(("t",), "300"), "'t' must be an integer"),
        (2, _set(("robots", 0), ["r1", 0.0, 0.0]), r"robots\[0\] must be a list \[id, x, y"),
        (2, _set(("robots", 1, 0), "r9"), r"robots\[1\]: id 'r9' is not in the header"),
        (5, _set(("robots", 0, 1), "far"), r"robots\[0\]: expected numbers"),
        (5, _set(("humans", 0, 4), "yes"), r"humans\[0\]: expected true or false"),
        (2, _set(("events",), {"encounter": {}}), "'events' must be a list"),
        (2, _set(("events",), [{"seq": 1, "encounter": {}, "collision": {}}]), "one event kind"),
    ],
)
def test_malformed_lines_raise_record_error_naming_the_line(
    corridor_run: tuple[Path, World], tmp_path: Path, lineno: int, change: object, message: str
) -> None:
    lines = corridor_run[0].read_text().splitlines()[:10]
    bad = tmp_path / "bad.jsonl"
    bad.write_text("\n".join(_mutate(lines, lineno, change)) + "\n")
    with pytest.raises(RecordError, match=message) as info:
        load_record(bad)
    assert f"bad.jsonl:{lineno}:" in str(info.value)
    assert isinstance(info.value, AisleError) and isinstance(info.value, ValueError)


def test_lines_after_the_end_and_empty_files_are_rejected(
    corridor_run: tuple[Path, World], tmp_path: Path
) -> None:
    lines = corridor_run[0].read_text().splitlines()
    late = tmp_path / "late.jsonl"
    late.write_text("\n".join([*lines, lines[1]]) + "\n")
    with pytest.raises(RecordError, match=rf"late.jsonl:{len(lines) + 1}: 'cycle' line after"):
        load_record(late)
    empty = tmp_path / "empty.jsonl"
    empty.write_text("\n")
    with pytest.raises(RecordError, match="no header line"):
        load_record(empty)
    with pytest.raises(RecordError, match="cannot read record"):
        load_record(tmp_path / "missing.jsonl")


# --------------------------------------------------------------------------- rendering


def _record_and_layout(path: Path) -> tuple[Record, Layout]:
    return load_record(path), load_layout("default")


def test_png_shows_the_run(default_run: Path, tmp_path: Path) -> None:
    record, layout = _record_and_layout(default_run)
    assert record.events_of("encounter") and record.humans.deviating.any()
    out = render_replay_png(record, layout, tmp_path / "run.png")
    assert out.read_bytes().startswith(PNG_MAGIC)
    image = imread(out)
    assert image.shape[1] >= 1000 and image.shape[0] >= 700
    assert image[..., :3].std() > 0.1  # not a blank canvas
    assert plt.get_fignums() == []


def test_png_of_a_window_and_of_the_corridor(
    corridor_run: tuple[Path, World], tmp_path: Path
) -> None:
    record = load_record(corridor_run[0])
    out = render_replay_png(record, corridor(human_y=0.5), tmp_path / "w.png", t_from=1, t_to=9)
    assert out.stat().st_size > 10_000
    with pytest.raises(RecordError, match="no cycle"):
        render_replay_png(record, corridor(), tmp_path / "none.png", t_from=50)


def test_gif_animates_the_run(default_run: Path, tmp_path: Path) -> None:
    record, layout = _record_and_layout(default_run)
    out = render_replay_gif(record, layout, tmp_path / "run.gif", max_frames=12)
    with Image.open(out) as gif:
        assert gif.format == "GIF"
        assert 1 < gif.n_frames <= 12
        first = np.asarray(gif.convert("RGB"))
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB"))
    assert (first != last).any()  # things moved
    assert plt.get_fignums() == []


def test_gif_frames_follow_speed_and_fps(corridor_run: tuple[Path, World], tmp_path: Path) -> None:
    record = load_record(corridor_run[0])
    out = render_replay_gif(
        record, corridor(human_y=0.5), tmp_path / "c.gif", fps=5, speed=5.0, t_to=6.0
    )
    with Image.open(out) as gif:
        assert gif.n_frames == 6  # 0.1 .. 6.0 s, one sim second per frame


# --------------------------------------------------------------------------------- CLI


def test_cli_replay_prints_the_summary_and_writes_the_png(
    default_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cli.png"
    assert main(["replay", str(default_run), "--png", str(out), "--from", "5", "--to", "25"]) == 0
    printed = capsys.readouterr().out
    assert "30 s" in printed and "counters: " in printed and f"wrote {out}" in printed
    assert out.read_bytes().startswith(PNG_MAGIC)


def test_cli_replay_needs_an_output(default_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(default_run)]) == 2
    assert "--png" in capsys.readouterr().err


def test_cli_replay_reports_a_malformed_record(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"kind": "cycle"}\n')
    assert main(["replay", str(bad), "--png", str(tmp_path / "x.png")]) == 2
    assert "bad.jsonl:1: the first line must be the header" in capsys.readouterr().err
