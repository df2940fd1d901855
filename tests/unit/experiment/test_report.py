"""The experiment report from a synthetic runs.jsonl: Table I cells, changes, safety, figures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from services.cli import main
from services.experiment.report import Stat, relative_change, render_markdown, write_report
from services.experiment.runner import write_results

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ROBOT = {"nhir": (50, 54, 58), "shir": (40, 41, 45), "phir": (52, 56, 60)}
HUMAN = {"nhir": (8, 10, 12), "shir": (8, 8, 8), "phir": (11, 12, 16)}
ENCOUNTERS = {"nhir": (60, 66, 72), "shir": (6, 6, 6), "phir": (6, 5, 7)}


def row(mode: str, humans: int, run: int, **extra: Any) -> dict[str, Any]:
    """A completed run as the runner writes it (750 s)."""
    robot, human, encounters = ROBOT[mode][run - 1], HUMAN[mode][run - 1], ENCOUNTERS[mode][run - 1]
    data: dict[str, Any] = {
        "mode": mode,
        "humans": humans,
        "run": run,
        "seed": run - 1,
        "site": f"exp-{mode}-h{humans}-r{run:02d}",
        "record": f"records/exp-{mode}-h{humans}-r{run:02d}.jsonl",
        "status": "ok",
        "duration_s": 750.0,
        "robot_deliveries": robot,
        "human_deliveries": human,
        "total_deliveries": robot + human,
        "encounters": encounters,
        "encounters_per_min": encounters / 12.5,
        "encounter_times_s": [10.0 * (k + 1) for k in range(encounters)],
        "collisions": 0,
        "safety_stops": encounters,
        "replans_by_cause": {"new_job": 100 + run},
        "human_replans_by_cause": {"human_plan": 10},
        "hir_detection_delay_s": None if mode == "nhir" else 1.5,
        "hir_service": mode != "nhir",
    }
    data.update(extra)
    return data


@pytest.fixture
def out(tmp_path: Path) -> Path:
    rows = [row(m, h, r) for h in (1, 3) for m in ("nhir", "shir", "phir") for r in (1, 2, 3)]
    rows.append(
        {
            "mode": "phir",
            "humans": 3,
            "run": 4,
            "seed": 3,
            "site": "exp-phir-h3-r04",
            "record": "records/exp-phir-h3-r04.jsonl",
            "status": "failed",
            "error": "fleet exited with code 2 before the simulator finished",
        }
    )
    write_results(tmp_path, rows)
    config = {"runs": 3, "seed": 0, "duration_s": 750.0, "robots": 20, "layout": "default"}
    (tmp_path / "experiment.json").write_text(json.dumps({**config, "parallel": 2}))
    return tmp_path


def table_row(text: str, label: str) -> list[str]:
    """The cells of the Markdown table row that starts with ``label``."""
    line = next(line for line in text.splitlines() if line.startswith(f"| {label} |"))
    return [cell.strip() for cell in line.strip("|").split("|")][1:]


def test_table_one_has_mean_and_sample_std_beside_the_paper(out: Path):
    text = write_report(out).read_text()
    # columns: NHIR, paper, SHIR, paper, PHIR, paper
    assert table_row(text, "one human: robot deliveries") == [
        "54.0 ± 4.0",
        "57.9",
        "42.0 ± 2.6",
        "53.2",
        "56.0 ± 4.0",
        "58.1",
    ]
    assert table_row(text, "one human: human deliveries")[::2] == [
        "10.0 ± 2.0",
        "8.0 ± 0.0",
        "13.0 ± 2.6",
    ]
    assert table_row(text, "one human: total")[0] == "64.0 ± 6.0"
    assert table_row(text, "one human: encounters / min")[:2] == ["5.28 ± 0.48", "5.40"]
    assert table_row(text, "three humans: encounters / min")[1] == "0.13"
    # the failed run is not in the statistics, and it is listed
    assert table_row(text, "three humans: robot deliveries")[4] == "56.0 ± 4.0"
    assert "## Failed runs" in text and "`exp-phir-h3-r04`: fleet exited" in text
    assert "Runs completed: 18 of 19." in text


def test_changes_phir_vs_nhir_ours_and_the_papers(out: Path):
    text = write_report(out).read_text()
    assert table_row(text, "human deliveries, one human") == ["+30 %", "3", "+28 %"]
    assert table_row(text, "human deliveries, three humans") == ["+30 %", "3", "+207 %"]
    assert table_row(text, "total, three humans")[2] == "+29 %"
    assert table_row(text, "encounters / min, one human") == ["−91 %", "3", "−91 %"]


def test_changes_compare_only_job_sets_that_completed_in_both_modes():
    rows = [
        row("nhir", 1, 1),  # human deliveries 8
        row("phir", 1, 1),  # 11
        row("nhir", 1, 2),  # 10; its PHIR run failed: job set 2 is left out
        {**row("phir", 1, 2), "status": "failed"},
        row("phir", 1, 3),  # 16; no NHIR run: left out
    ]
    text = render_markdown(rows)
    assert table_row(text, "human deliveries, one human")[:2] == ["+38 %", "1"]  # 11 vs 8


def test_collisions_are_checked_and_named(out: Path):
    assert (
        "**Collisions: 0 in 18 completed runs** (OK: must be 0)." in write_report(out).read_text()
    )
    rows = [row("nhir", 1, 1, collisions=2), row("phir", 1, 1)]
    text = render_markdown(rows)
    assert "(**FAIL**: must be 0)" in text
    assert "`exp-nhir-h1-r01`: 2 collision(s), record `records/exp-nhir-h1-r01.jsonl`" in text


def test_figures_are_written_and_the_cli_rebuilds_the_report(out: Path, capsys):
    assert main(["experiment-report", "--out", str(out)]) == 0
    assert "report.md" in capsys.readouterr().out
    for name in ("metrics.png", "encounters_over_time.png"):
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000
    assert "![Table I measures per mode](metrics.png)" in (out / "report.md").read_text()
    assert (
        (out / "runs.csv")
        .read_text()
        .splitlines()[0]
        .startswith(
            "mode,humans,run,seed,status,robot_deliveries,human_deliveries,total_deliveries,"
            "encounters_per_min,collisions"
        )
    )


def test_a_single_run_has_no_std_and_short_runs_are_flagged():
    assert Stat.of([3.0]) == Stat(3.0, None, 1)
    assert Stat.of([3.0]).text() == "3.0"
    assert Stat.of([]) is None
    assert relative_change(1.0, 0.0) is None
    text = render_markdown([row("nhir", 1, 1, duration_s=120.0)], {"runs": 2, "duration_s": 120})
    assert table_row(text, "one human: robot deliveries")[0] == "50.0 (n=1)"
    assert "not comparable" in text


def test_encounters_by_situation_are_a_row_each_the_rare_summed():
    from services.experiment.report import situations_table

    rows = [
        row("nhir", 1, 1, encounters_by_situation={"walking / moving": 3, "waiting / moving": 1}),
        row("nhir", 1, 2, encounters_by_situation={"walking / moving": 1, "idle / lifting": 0}),
        row("phir", 1, 1, encounters_by_situation={"waiting / moving": 2}),
    ]
    lines = situations_table(rows, least=1.0)
    assert lines[0] == "| worker / robot | 1 / NHIR | 1 / PHIR |"
    assert lines[2:] == [
        "| waiting / moving | 0.5 | 2.0 |",
        "| walking / moving | 2.0 | 0.0 |",
    ], "means per run, most frequent in all first; idle / lifting (never 1.0) is in no row"
    rare = situations_table(rows, least=2.5)
    assert rare[-1] == "| other | 2.5 | 2.0 |", "what is rare everywhere is summed"
    assert situations_table([row("nhir", 1, 1)]) == ["(none)"]


def test_a_mode_of_ours_has_its_column_without_a_paper_one_and_its_own_section(tmp_path: Path):
    ROBOT["phir-partial"], HUMAN["phir-partial"] = (52, 56, 60), (22, 24, 32)  # human x2
    ENCOUNTERS["phir-partial"] = (6, 5, 7)
    try:
        modes = ("nhir", "phir", "phir-partial")
        write_results(tmp_path, [row(m, 1, r) for m in modes for r in (1, 2, 3)])
        parts = [
            {"modes": ["nhir", "phir"], "runs_total": 6, "wall_s": 600.0},
            {"modes": ["phir-partial"], "runs_total": 3, "wall_s": 330.0},
        ]
        config = {"runs": 3, "seed": 0, "duration_s": 750.0, "robots": 20, "parts": parts}
        (tmp_path / "experiment.json").write_text(json.dumps(config))
        text = write_report(tmp_path).read_text()
    finally:
        for table in (ROBOT, HUMAN, ENCOUNTERS):
            del table["phir-partial"]
    header = next(line for line in text.splitlines() if line.startswith("| | NHIR |"))
    assert header == "| | NHIR | paper | PHIR | paper | PHIR-PARTIAL |"
    assert table_row(text, "one human: human deliveries") == [
        "10.0 ± 2.0",
        "9.4",
        "13.0 ± 2.6",
        "12.0",
        "26.0 ± 5.3",
    ]
    section = text.split("## Beyond the paper: PHIR-PARTIAL", 1)[1]
    assert "`aisle hap --evasion partial`" in section
    assert table_row(section, "human deliveries, one human") == ["+100 %", "3"]
    assert "## Beyond the paper: PHIR-NEAR" not in text, "no section for a mode not run"
    assert (
        "Run in parts: nhir, phir (6 runs) in 10.0 min; phir-partial (3 runs) in 5.5 min." in text
    )


def test_the_verdict_checks_each_of_the_papers_claims_on_our_means(out: Path):
    from services.experiment.report import load_runs, verdict

    rows = load_runs(out)  # PHIR ahead of both on every count, encounters at a tenth
    assert [holds for _claim, holds in verdict(rows)] == [True] * 9
    fewer = [r for r in rows if not (r["mode"] == "phir" and r["humans"] == 3)]
    worse = [  # one worker: PHIR's human deliveries 9 a run, NHIR's 10 on average, SHIR's 8
        {**r, "human_deliveries": 9, "total_deliveries": r["robot_deliveries"] + 9}
        if r["mode"] == "phir" and r["humans"] == 1
        else r
        for r in fewer
    ]
    claims = dict(verdict(worse))
    assert claims["PHIR ≥ NHIR on human deliveries, one human"] is False
    assert claims["PHIR ≥ SHIR on human deliveries, one human"] is True
    assert claims["PHIR ≥ NHIR on total deliveries, one human"] is True  # 65 against 64
    assert claims["PHIR ≥ SHIR on human deliveries, three humans"] is None  # not measured
    assert claims["PHIR's encounters at most 50 % of NHIR's, one human"] is True
    assert "**no**" in render_markdown(worse) and "not measured" in render_markdown(worse)
