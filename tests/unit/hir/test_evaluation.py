"""Goal-prediction evaluation: file formats, segmentation, results, converters and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from services.cli import main
from services.common.errors import ConfigError
from services.hir.datasets import (
    CONVERTERS,
    DATA_ROOT,
    OccupancyGrid,
    Trajectory,
    convert,
    read_goals,
    read_occupancy,
    read_tracks,
    segment_trajectories,
    write_goals,
    write_occupancy,
    write_tracks,
)
from services.hir.eval_cli import CONVERT_CHOICES
from services.hir.evaluation import PHIS, PREDICTORS, EvalConfig, evaluate

GOALS = {"A": (1.0, 1.0), "B": (11.0, 1.0), "C": (6.0, 7.0)}
STEP_S = 0.4
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def leg(start: tuple[float, float], end: tuple[float, float], speed: float = 1.0) -> np.ndarray:
    """Points every 0.4 s on the straight walk from ``start`` to ``end`` (end excluded)."""
    a, b = np.array(start), np.array(end)
    steps = max(1, int(np.ceil(np.hypot(*(b - a)) / (speed * STEP_S))))
    return a + (b - a) * (np.arange(steps) / steps)[:, None]


def trajectory(person: str, run: str, parts: list[np.ndarray], t0: float = 0.0) -> Trajectory:
    xy = np.vstack(parts)
    return Trajectory(person, run, t0 + STEP_S * np.arange(len(xy)), xy)


def synthetic(persons: int = 8, runs: int = 2, seed: int = 1) -> list[Trajectory]:
    """Workers walking between the three goals with some sway, dwelling 2 s at each goal."""
    rng = np.random.default_rng(seed)
    names = list(GOALS)
    tracks = []
    for p in range(persons):
        here = names[p % 3]
        parts = [np.tile(GOALS[here], (5, 1))]
        for _ in range(5):
            there = rng.choice([n for n in names if n != here])
            walk = leg(GOALS[here], GOALS[there])
            parts += [walk + rng.normal(0.0, 0.05, walk.shape), np.tile(GOALS[there], (5, 1))]
            here = there
        tracks.append(trajectory(f"p{p}", f"run{p % runs}" if runs else "", parts, 100.0 * p))
    return tracks


# --------------------------------------------------------------------------- segmentation


def test_segments_run_from_leaving_a_goal_to_reaching_the_next() -> None:
    a_to_b = trajectory(
        "walker",
        "r",
        [np.tile(GOALS["A"], (3, 1)), leg(GOALS["A"], GOALS["B"]), leg(GOALS["B"], (7.5, 5.0))],
    )
    hop = trajectory("hopper", "r", [leg((5.0, 4.5), GOALS["C"]), np.tile(GOALS["C"], (2, 1))])
    segments, stats = segment_trajectories([a_to_b, hop], GOALS)
    assert [s.label for s in segments] == ["B"]
    segment = segments[0]
    goal_xy = np.array(list(GOALS.values()))
    assert np.hypot(*(segment.xy[0] - goal_xy).T).min() >= 1.0  # left A
    assert np.hypot(*(segment.xy[-1] - np.array(GOALS["B"]))) < 1.0  # reached B
    assert np.hypot(*(segment.xy[1:-1, None] - goal_xy).transpose(2, 0, 1)).min() >= 1.0
    assert stats.dropped_mid_scene == 1  # B -> (7.5, 5) ends in the middle of the room
    assert stats.dropped_short == 1  # the hop to C is under 3 m
    # a track that ends near a goal counts with a larger end radius
    segments, stats = segment_trajectories([a_to_b], GOALS, end_radius=4.0)
    assert [s.label for s in segments] == ["B", "C"] and stats.by_end_radius == 1


def test_time_gaps_cut_tracks() -> None:
    first = leg(GOALS["A"], (6.0, 1.0))  # half-way to B, then the tracker loses the walker
    track = Trajectory(
        "gappy",
        "",
        np.r_[STEP_S * np.arange(len(first)), 100.0 + STEP_S * np.arange(4)],
        np.vstack([first, np.tile(GOALS["B"], (4, 1))]),
    )
    segments, stats = segment_trajectories([track], GOALS)
    assert stats.pieces == 2 and stats.dropped_mid_scene == 1 and not segments


def test_files_round_trip(tmp_path: Path) -> None:
    tracks = synthetic(persons=2)
    write_tracks(tmp_path / "tracks.csv", tracks)
    write_goals(tmp_path / "goals.csv", GOALS)
    back = read_tracks(tmp_path / "tracks.csv")
    assert [t.person for t in back] == ["p0", "p1"] and back[1].run == "run1"
    assert np.allclose(back[0].xy, tracks[0].xy, atol=1e-4)
    assert read_goals(tmp_path / "goals.csv") == GOALS
    free = np.ones((4, 6), dtype=bool)
    free[0, 2] = False  # bottom row
    write_occupancy(tmp_path / "map.txt", OccupancyGrid(free, 0.5, (-1.0, 2.0)))
    grid = read_occupancy(tmp_path / "map.txt")
    assert np.array_equal(grid.free, free) and grid.origin == (-1.0, 2.0)
    (tmp_path / "bad.csv").write_text("t,person,x\n0,p,1\n")
    with pytest.raises(ConfigError, match="missing column"):
        read_tracks(tmp_path / "bad.csv")


# --------------------------------------------------------------------------- evaluation


def test_results_follow_the_schema() -> None:
    results = evaluate(synthetic(), GOALS, None, EvalConfig(bootstrap=100))
    assert results["segments"] == 8 * 5
    assert results["split"]["kind"] == "leave-one-run-out"
    assert list(results["estimators"]) == list(PREDICTORS)
    for per_phi in results["estimators"].values():
        assert list(per_phi) == [f"{phi:.1f}" for phi in PHIS]
        for entry in per_phi.values():
            assert 0.0 <= entry["accuracy"] <= 1.0
            assert 0.0 <= entry["commit_fraction"] <= 1.0
            assert entry["nll"] >= 0.0
            low, high = entry["accuracy_ci"]
            assert low <= entry["accuracy"] + 1e-9 and entry["accuracy"] <= high + 1e-9
    hmm, uniform = results["estimators"]["hmm"], results["estimators"]["uniform"]
    assert uniform["0.5"]["accuracy"] == pytest.approx(1 / 3, abs=1e-4)
    assert hmm["0.9"]["accuracy"] > 0.9 and hmm["0.9"]["nll"] < uniform["0.9"]["nll"]
    assert len(results["parameters"]["hmm"]["sharpness"]) == 2  # one per held-out run


def test_time_blocks_without_runs_and_a_map() -> None:
    free = np.ones((20, 28), dtype=bool)
    free[6:14, 13] = False  # a short wall in the middle of the room
    grid = OccupancyGrid(free, 0.5, (-1.0, -2.0))
    results = evaluate(synthetic(runs=0), GOALS, grid, EvalConfig(folds=4, bootstrap=50))
    assert results["split"] == {"kind": "4 contiguous time blocks", "fold_sizes": [10] * 4}
    assert results["map"]["map_aware_bayes"] is True


# --------------------------------------------------------------------------- converters

needs_data = pytest.mark.skipif(not DATA_ROOT.is_dir(), reason="external data not available")


def test_converter_names_match_the_cli() -> None:
    assert tuple(CONVERTERS) == CONVERT_CHOICES


@needs_data
def test_thor_magni_rebuilds_trajectories_in_four_runs() -> None:
    dataset = convert("thor-magni")
    assert len(dataset.goals) == 7 and dataset.goals["1"] == pytest.approx((6.064, 1.589))
    runs = {t.run for t in dataset.trajectories}
    assert runs == {"run1", "run2", "run3", "run4"}
    assert sum(len(t.t) for t in dataset.trajectories) == 10040
    assert len({t.person for t in dataset.trajectories}) == len(dataset.trajectories)
    for track in dataset.trajectories:
        assert np.allclose(np.diff(track.t), 0.4, atol=1e-6)
        assert np.abs(track.xy).max() < 10.0  # metres, in the lab


@needs_data
def test_eth_and_zara_use_the_authors_destinations() -> None:
    eth = convert("eth")
    assert list(eth.goals) == ["d1", "d2", "d3", "d4"]
    assert eth.obstacles is not None and (~eth.obstacles.free).sum() > 50
    assert np.allclose(np.diff(eth.trajectories[0].t), 0.4)
    zara01, zara02 = convert("zara01"), convert("zara02")
    assert zara02.goals["d2"] == pytest.approx((-2.0, 10.0))
    shift = np.subtract(zara01.goals["d2"], zara02.goals["d2"])
    assert shift[1] == pytest.approx(15.66, abs=0.3) and abs(shift[0]) < 0.5


# --------------------------------------------------------------------------- CLI


def test_cli_runs_hir_eval_on_a_tiny_dataset(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_tracks(tmp_path / "tracks.csv", synthetic(persons=6, runs=3))
    write_goals(tmp_path / "goals.csv", GOALS)
    out = tmp_path / "out"
    code = main(
        [
            "hir-eval",
            "--tracks",
            str(tmp_path / "tracks.csv"),
            "--goals",
            str(tmp_path / "goals.csv"),
            "--out",
            str(out),
            "--bootstrap",
            "50",
        ]
    )
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert results["segments"] == 30 and set(results["estimators"]) == set(PREDICTORS)
    assert (out / "results.png").read_bytes().startswith(PNG_MAGIC)
    assert "hmm" in capsys.readouterr().out
    assert main(["hir-eval", "--tracks", "x", "--goals", "y", "--out", "z", "--folds", "1"]) == 2


@needs_data
def test_cli_converts(tmp_path: Path) -> None:
    assert main(["hir-convert", "zara02", "--out", str(tmp_path)]) == 0
    assert len(read_goals(tmp_path / "goals.csv")) == 4
    assert len({t.person for t in read_tracks(tmp_path / "tracks.csv")}) == 204
