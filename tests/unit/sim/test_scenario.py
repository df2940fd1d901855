"""Scenarios: the file round trip, validation naming the item, the generator, the CLI."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from services.cli import main
from services.common.layout import Layout, load_layout
from services.sim.scenario import (
    FORMAT,
    Scenario,
    ScenarioError,
    generate_job_sets,
    generate_scenario,
    load_scenario,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
    validate_scenario,
)
from services.sim.service import SimSettings, build_world


@pytest.fixture(scope="module")
def layout() -> Layout:
    return load_layout("default")


@pytest.fixture(scope="module")
def generated(layout: Layout) -> Scenario:
    return generate_scenario(layout, 7, robots=20, humans=2, duration_s=300.0)


def test_save_and_load_round_trip(generated: Scenario, layout: Layout, tmp_path: Path) -> None:
    path = save_scenario(generated, tmp_path / "s.json")
    loaded, loaded_layout = load_scenario(path)
    assert loaded == generated
    assert loaded_layout == layout
    assert json.loads(path.read_text())["format"] == FORMAT
    again = save_scenario(loaded, tmp_path / "again.json")
    assert again.read_bytes() == path.read_bytes()


Mutation = Callable[[dict[str, Any]], None]


def _robot_on_nowhere(data: dict[str, Any]) -> None:
    data["robots"][0]["node"] = "nowhere"


def _second_robot_on_first(data: dict[str, Any]) -> None:
    data["robots"][1]["node"] = data["robots"][0]["node"]


def _order_rack(data: dict[str, Any]) -> None:
    data["orders"][0]["rack"] = "R999"


def _order_rack_and_sku(data: dict[str, Any]) -> None:
    data["orders"][0]["sku"] = "SKU-0001"


def _assignment_kind(data: dict[str, Any]) -> None:
    data["humans"][0]["assignments"][0]["kind"] = "dance"


def _assignment_target(data: dict[str, Any]) -> None:
    data["humans"][0]["assignments"][1]["target"] = "nowhere"


def _human_start(data: dict[str, Any]) -> None:
    data["humans"][0]["start"] = "n0_5"  # a station: robots only


def _deviation_target(data: dict[str, Any]) -> None:
    data["deviations"][0]["targets"] = ["n0_5"]


def _deviation_human(data: dict[str, Any]) -> None:
    data["deviations"][0]["human"] = "h9"


def _three_targets(data: dict[str, Any]) -> None:
    data["deviations"][0]["targets"] = ["n6_1", "n26_1", "n6_18"]


def _duration(data: dict[str, Any]) -> None:
    data["duration_s"] = 0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (_robot_on_nowhere, "robot 'r001': unknown start node 'nowhere'"),
        (_second_robot_on_first, "robot 'r002': start node 'n10_0' already holds robot 'r001'"),
        (_order_rack, "order 'o7-0001': unknown rack 'R999'"),
        (_order_rack_and_sku, "order 'o7-0001': give exactly one of rack or sku"),
        (_assignment_kind, "assignment 'h1-a001': kind must be pick or maintenance"),
        (_assignment_target, "assignment 'h1-a002': unknown target 'nowhere'"),
        (_human_start, "human 'h1': start 'n0_5' is not a human-graph node"),
        (_deviation_target, "target 'n0_5' is not a human-graph node"),
        (_deviation_human, "unknown human 'h9'"),
        (_three_targets, "give one or two targets"),
        (_duration, "duration_s must be positive"),
    ],
)
def test_validation_names_the_offending_item(
    generated: Scenario, layout: Layout, change: Mutation, message: str
) -> None:
    data = json.loads(json.dumps(scenario_to_dict(generated)))
    change(data)
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, layout)
    assert message in str(info.value)


def test_structural_errors(generated: Scenario) -> None:
    data = scenario_to_dict(generated)
    with pytest.raises(ScenarioError, match="format must be"):
        scenario_from_dict({**data, "format": "aisle-scenario/0"})
    with pytest.raises(ScenarioError, match="KeyError"):
        scenario_from_dict({k: v for k, v in data.items() if k != "robots"})
    with pytest.raises(ScenarioError, match="TypeError"):
        scenario_from_dict({**data, "robots": [{"id": "r1", "node": "n10_0", "speed": 2}]})


def test_generator_is_deterministic_per_seed(layout: Layout) -> None:
    a = generate_scenario(layout, 11, humans=2)
    assert generate_scenario(layout, 11, humans=2) == a
    b = generate_scenario(layout, 12, humans=2)
    assert b != a
    assert [o.rack for o in a.orders] != [o.rack for o in b.orders]
    assert a.deviations != b.deviations


def test_generator_follows_its_rules(layout: Layout) -> None:
    s = generate_scenario(layout, 3, robots=10, humans=3, duration_s=600.0)
    assert [r.id for r in s.robots] == [f"r{i:03d}" for i in range(1, 11)]
    assert {r.node for r in s.robots} <= set(layout.chargers)
    assert all(0 <= o.at_s < 600 for o in s.orders)
    assert [o.at_s for o in s.orders] == sorted(o.at_s for o in s.orders)
    assert all(o.rack in layout.racks and not o.sku for o in s.orders)
    for human in s.humans:
        assert human.start in layout.entries
        assert len(human.assignments) == 30
        assert all(10.0 <= a.dwell_s <= 30.0 for a in human.assignments)
    assert all(d.at_s < 600 - 30 for d in s.deviations)
    assert all(len(d.targets) == 1 or d.change_after_s > 0 for d in s.deviations)
    with pytest.raises(ScenarioError, match="chargers"):
        generate_scenario(layout, 1, robots=len(layout.chargers) + 1)


def test_job_sets_are_unique(layout: Layout) -> None:
    sets = generate_job_sets(layout, 4, 6, duration_s=300.0)
    assert [s.seed for s in sets] == [4000 + i for i in range(6)]
    assert len({s.name for s in sets}) == 6
    assert len({tuple((o.at_s, o.rack) for o in s.orders) for s in sets}) == 6
    assert len({s.humans for s in sets}) == 6


@pytest.mark.parametrize(("robots", "humans"), [(0, 0), (1, 1), (20, 1), (59, 4)])
def test_every_generated_scenario_validates(layout: Layout, robots: int, humans: int) -> None:
    for seed in range(5):
        scenario = generate_scenario(layout, seed, robots=robots, humans=humans)
        validate_scenario(scenario, layout)
        assert scenario_from_dict(scenario_to_dict(scenario), layout) == scenario


# --------------------------------------------------------------------------------- CLI


def test_cli_generate_validate_and_show(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sub" / "s.json"
    assert main(["scenario", "generate", "--seed", "3", "--humans", "2", "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    scenario, _layout = load_scenario(out)
    assert scenario.seed == 3 and len(scenario.robots) == 20 and len(scenario.humans) == 2
    assert scenario.duration_s == 750.0
    # the very scenario `aisle sim --seed 3 --humans 2 --duration 750` generates for itself
    settings = SimSettings(seed=3, robots=20, humans=2, layout="default", duration_s=750.0)
    assert scenario == build_world(settings)[1]
    assert main(["scenario", "validate", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"{out}: valid" in printed and "robots 20" in printed
    assert main(["scenario", "show", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "r001@n10_0" in printed and "h2: starts at" in printed
    assert f"deviations ({len(scenario.deviations)})" in printed


def test_cli_generate_job_sets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "sets"
    argv = ["scenario", "generate", "--seed", "2", "--count", "10", "--robots", "5"]
    assert main([*argv, "--duration", "120", "--out", str(folder)]) == 0
    files = sorted(folder.iterdir())
    assert [f.name for f in files] == [f"job-set-{i:02d}.json" for i in range(1, 11)]
    assert [load_scenario(f)[0].seed for f in files] == [2000 + i for i in range(10)]
    assert capsys.readouterr().out.count("wrote") == 10


def test_cli_reports_invalid_files_and_options(
    generated: Scenario, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = scenario_to_dict(generated)
    data["orders"][0]["rack"] = "R999"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert main(["scenario", "validate", str(bad)]) == 2
    assert "unknown rack 'R999'" in capsys.readouterr().err
    assert main(["scenario", "show", str(tmp_path / "missing.json")]) == 2
    assert "missing.json" in capsys.readouterr().err
    argv = ["scenario", "generate", "--seed", "1", "--out", str(tmp_path / "x.json")]
    assert main([*argv, "--robots", "500"]) == 2
    assert "chargers" in capsys.readouterr().err
    assert main([*argv, "--count", "0"]) == 2
    assert "--count" in capsys.readouterr().err
