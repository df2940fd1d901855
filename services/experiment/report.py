"""The experiment's report: ``report.md`` (the paper's Table I beside ours) and its figures.

:func:`write_report` reads ``OUT/runs.jsonl`` (and ``OUT/experiment.json`` when present) and
writes ``OUT/report.md``, ``OUT/metrics.png`` (bars with error bars per metric, mode and
worker count, the paper's values marked) and ``OUT/encounters_over_time.png`` (cumulative
encounters, mean per mode). Only runs with ``status: ok`` enter the statistics: mean ± the
sample standard deviation (n - 1; none for a single run).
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

from services.experiment.runner import HIR_MODES, MODES, OUR_MODES, PAPER_MODES

TABLE_METRICS = (
    ("robot_deliveries", "robot deliveries"),
    ("human_deliveries", "human deliveries"),
    ("total_deliveries", "total"),
    ("encounters_per_min", "encounters / min"),
)
"""The rows of the paper's Table I, per worker count: metric key and label."""

PAPER_TABLE: dict[int, dict[str, dict[str, float]]] = {
    1: {
        "robot_deliveries": {"nhir": 57.9, "shir": 53.2, "phir": 58.1},
        "human_deliveries": {"nhir": 9.4, "shir": 8.8, "phir": 12.0},
        "total_deliveries": {"nhir": 67.3, "shir": 62.0, "phir": 70.1},
        "encounters_per_min": {"nhir": 5.40, "shir": 0.39, "phir": 0.49},
    },
    3: {
        "robot_deliveries": {"nhir": 48.5, "shir": 31.7, "phir": 57.4},
        "human_deliveries": {"nhir": 3.0, "shir": 4.4, "phir": 9.2},
        "total_deliveries": {"nhir": 51.5, "shir": 36.1, "phir": 66.6},
        "encounters_per_min": {"nhir": 0.13, "shir": 0.13, "phir": 0.13},
    },
}
"""The paper's Table I (mean of ten 750 s runs): humans -> metric -> mode -> value."""
PAPER_DURATION_S = 750.0

CHANGES = (
    ("human_deliveries", 1),
    ("human_deliveries", 3),
    ("total_deliveries", 1),
    ("total_deliveries", 3),
    ("encounters_per_min", 1),
    ("encounters_per_min", 3),
)
"""The relative changes PHIR vs NHIR the report compares: metric and worker count."""

OTHER_METRICS = (
    ("safety_stops", "safety stops", 1),
    ("replans", "fleet replans", 0),
    ("plan_latency_ms_p50", "plan latency p50 (ms)", 2),
    ("plan_latency_ms_p95", "plan latency p95 (ms)", 2),
    ("human_replans", "human replans", 1),
    ("human_waiting_s", "worker-s waiting for a plan", 1),
    ("human_stopped_s", "worker-s told to stop", 1),
    ("deviations", "deviations", 1),
    ("hir_detected", "HIR detected (fraction)", 2),
    ("hir_detection_delay_s", "HIR detection delay (s)", 2),
    ("hir_destination_predicted", "destination predicted (fraction)", 2),
)
"""Further measures: metric key, label and decimals."""

MODE_COLOURS = {
    "nhir": "#8c8c8c",
    "shir": "#f28e2b",
    "phir": "#1f77b4",
    "phir-near": "#2ca02c",
    "phir-partial": "#9467bd",
    "phir-near-partial": "#d62728",
}
OUR_MODE_TEXT = {
    "phir-near": "PHIR-NEAR is PHIR whose human-aware planner interrupts only the robots within "
    "8 m of the worker or of their path (`aisle hap --interrupt near`) instead of every robot "
    "in the warehouse.",
    "phir-partial": "PHIR-PARTIAL is PHIR whose evasive manoeuvre is partial (`aisle hap "
    "--evasion partial`): when some robots find no refuge, the worker is planned around them "
    "(no node within safety region 2 of them) and the evasion is asked again for that path, "
    "three requests at most, instead of the worker waiting for every robot in the way.",
    "phir-near-partial": "PHIR-NEAR-PARTIAL is PHIR with both: only the robots near the worker "
    "are interrupted, and the evasion is partial.",
}
"""What each of our modes changes, for the report."""
DECIMALS = {"encounters_per_min": 2}


@dataclass(frozen=True, slots=True)
class Stat:
    """Mean and sample standard deviation (None for fewer than two values) of ``n`` values."""

    mean: float
    std: float | None
    n: int

    @classmethod
    def of(cls, values: Sequence[float]) -> Stat | None:
        """The statistics of ``values``; None when there are none."""
        if not values:
            return None
        array = np.asarray(values, dtype=float)
        std = float(array.std(ddof=1)) if len(array) > 1 else None
        return cls(float(array.mean()), std, len(array))

    def text(self, decimals: int = 1) -> str:
        """``mean ± std`` (just the mean for one value)."""
        mean = f"{self.mean:.{decimals}f}"
        return mean if self.std is None else f"{mean} ± {self.std:.{decimals}f}"


def load_runs(out: Path) -> list[dict[str, Any]]:
    """The rows of ``OUT/runs.jsonl``."""
    with (out / "runs.jsonl").open() as lines:
        return [json.loads(line) for line in lines if line.strip()]


def humans_label(humans: int) -> str:
    """``one human``, ``three humans``, ``5 humans``."""
    words = {0: "no", 1: "one", 2: "two", 3: "three"}
    return f"{words.get(humans, str(humans))} human{'' if humans == 1 else 's'}"


def ok_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The runs that completed."""
    return [r for r in rows if r.get("status") == "ok"]


def stat(rows: list[dict[str, Any]], humans: int, mode: str, metric: str) -> Stat | None:
    """The statistics of ``metric`` over the completed runs of one worker count and mode."""
    values = [
        float(r[metric])
        for r in ok_rows(rows)
        if r["humans"] == humans and r["mode"] == mode and r.get(metric) is not None
    ]
    return Stat.of(values)


def modes_of(rows: list[dict[str, Any]]) -> list[str]:
    """The modes present, in the paper's order."""
    present = {r["mode"] for r in rows}
    return [m for m in MODES if m in present] + sorted(present - set(MODES))


def humans_of(rows: list[dict[str, Any]]) -> list[int]:
    """The worker counts present, ascending."""
    return sorted({int(r["humans"]) for r in rows})


def relative_change(new: float, old: float) -> float | None:
    """``(new - old) / old`` in percent; None when ``old`` is 0."""
    return None if old == 0 else (new - old) / old * 100


def _percent(value: float | None) -> str:
    return "–" if value is None else f"{value:+.0f} %".replace("-", "−")


def _cell(s: Stat | None, decimals: int, expected_n: int | None) -> str:
    if s is None:
        return "–"
    text = s.text(decimals)
    return text if expected_n is None or s.n == expected_n else f"{text} (n={s.n})"


def _paper(humans: int, metric: str, mode: str) -> str:
    value = PAPER_TABLE.get(humans, {}).get(metric, {}).get(mode)
    return "–" if value is None else f"{value:.{DECIMALS.get(metric, 1)}f}"


def table_one(rows: list[dict[str, Any]], expected_n: int | None = None) -> list[str]:
    """The paper's Table I layout, our mean ± std beside the paper's value per mode (our own
    modes, which the paper has not, without a paper column)."""
    modes = modes_of(rows)
    head = "| |" + "".join(
        f" {m.upper()} |" + (" paper |" if m in PAPER_MODES else "") for m in modes
    )
    rule = "|---|" + "".join("---|---|" if m in PAPER_MODES else "---|" for m in modes)
    lines = [head, rule]
    for humans in humans_of(rows):
        for metric, label in TABLE_METRICS:
            decimals = DECIMALS.get(metric, 1)
            cells = "".join(
                f" {_cell(stat(rows, humans, m, metric), decimals, expected_n)} |"
                + (f" {_paper(humans, metric, m)} |" if m in PAPER_MODES else "")
                for m in modes
            )
            lines.append(f"| {humans_label(humans)}: {label} |{cells}")
    return lines


def paired(rows: list[dict[str, Any]], humans: int, modes: Sequence[str]) -> list[dict[str, Any]]:
    """The completed runs of job sets (``run``) that completed in every one of ``modes``."""
    cell = [r for r in ok_rows(rows) if r["humans"] == humans and r["mode"] in modes]
    runs = {r["run"] for r in cell}
    complete = {n for n in runs if {r["mode"] for r in cell if r["run"] == n} >= set(modes)}
    return [r for r in cell if r["run"] in complete]


def changes_table(rows: list[dict[str, Any]]) -> list[str]:
    """PHIR vs NHIR, ours and the paper's, for the metrics of :data:`CHANGES`.

    Ours compares the means over the job sets that completed in both modes (paired), so a
    failed run does not set one job set against another.
    """
    lines = ["| PHIR vs NHIR | ours | job sets | paper |", "|---|---|---|---|"]
    labels = dict(TABLE_METRICS)
    for metric, humans in CHANGES:
        if humans not in humans_of(rows):
            continue
        pairs = paired(rows, humans, ("nhir", "phir"))
        phir, nhir = (stat(pairs, humans, mode, metric) for mode in ("phir", "nhir"))
        ours = relative_change(phir.mean, nhir.mean) if phir and nhir else None
        paper = PAPER_TABLE[humans][metric]
        theirs = relative_change(paper["phir"], paper["nhir"])
        lines.append(
            f"| {labels[metric]}, {humans_label(humans)} | {_percent(ours)} | "
            f"{len(pairs) // 2} | {_percent(theirs)} |"
        )
    return lines


ENCOUNTERS_WELL_BELOW = 0.5
""""Well below" in the issue's bar, read as: PHIR's encounters per minute with one worker at
most half of NHIR's (the paper's are 9 % of NHIR's)."""


def verdict(rows: list[dict[str, Any]]) -> list[tuple[str, bool | None]]:
    """The paper's qualitative result, claim by claim, on our means: PHIR at least NHIR and
    at least SHIR on human and on total deliveries, with one and with three workers, and
    PHIR's encounters with one worker well below NHIR's (:data:`ENCOUNTERS_WELL_BELOW`).
    None where a mode or worker count is missing."""
    claims: list[tuple[str, bool | None]] = []
    for humans in (1, 3):
        for metric, name in (("human_deliveries", "human"), ("total_deliveries", "total")):
            phir = stat(rows, humans, "phir", metric)
            for other in ("nhir", "shir"):
                base = stat(rows, humans, other, metric)
                holds = None if phir is None or base is None else phir.mean >= base.mean
                label = f"PHIR ≥ {other.upper()} on {name} deliveries, {humans_label(humans)}"
                claims.append((label, holds))
    phir, nhir = (
        stat(rows, 1, "phir", "encounters_per_min"),
        stat(rows, 1, "nhir", "encounters_per_min"),
    )
    holds = None if phir is None or nhir is None else phir.mean <= ENCOUNTERS_WELL_BELOW * nhir.mean
    claims.append(
        (
            f"PHIR's encounters at most {ENCOUNTERS_WELL_BELOW * 100:.0f} % of NHIR's, one human",
            holds,
        )
    )
    return claims


def verdict_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The verdict as a table, with how many claims hold."""
    claims = verdict(rows)
    known = [holds for _label, holds in claims if holds is not None]
    lines = [
        f"The paper's result, claim by claim, on our means: {sum(known)} of {len(claims)} hold"
        + (f" ({len(claims) - len(known)} not measured)." if len(known) < len(claims) else ".")
        + ' Where they do not, the causes we found are in the README ("What we measure, and '
        'where it differs from the paper"); the measures behind them are under Other measures.',
        "",
        "| claim | holds |",
        "|---|---|",
    ]
    text = {True: "yes", False: "**no**", None: "not measured"}
    lines += [f"| {label} | {text[holds]} |" for label, holds in claims]
    return lines


def ours_table(rows: list[dict[str, Any]], mode: str) -> list[str]:
    """Our improvement against PHIR on the same job sets (paired), for the metrics of
    :data:`CHANGES`; empty when the runs do not include ``mode``."""
    if mode not in modes_of(rows):
        return []
    lines = [f"| {mode.upper()} vs PHIR | change | job sets |", "|---|---|---|"]
    labels = dict(TABLE_METRICS)
    for metric, humans in CHANGES:
        if humans not in humans_of(rows):
            continue
        pairs = paired(rows, humans, ("phir", mode))
        ours, phir = (stat(pairs, humans, m, metric) for m in (mode, "phir"))
        change = relative_change(ours.mean, phir.mean) if ours and phir else None
        lines.append(
            f"| {labels[metric]}, {humans_label(humans)} | {_percent(change)} | {len(pairs) // 2} |"
        )
    return lines


def ours_sections(rows: list[dict[str, Any]]) -> list[str]:
    """One "beyond the paper" section per mode of ours in the runs: what it changes and its
    change against PHIR on the same job sets."""
    lines: list[str] = []
    for mode in OUR_MODES:
        table = ours_table(rows, mode)
        if not table:
            continue
        lines += [
            f"## Beyond the paper: {mode.upper()}",
            "",
            f"{OUR_MODE_TEXT[mode]} Relative change of the means against PHIR, on the same "
            "job sets.",
            "",
            *table,
            "",
        ]
    return lines


def safety_section(rows: list[dict[str, Any]]) -> list[str]:
    """Collisions (which must be 0) and the other safety counters, per worker count and mode."""
    done = ok_rows(rows)
    total = sum(int(r["collisions"]) for r in done)
    verdict = f"**Collisions: {total} in {len(done)} completed runs** " + (
        "(OK: must be 0)." if total == 0 else "(**FAIL**: must be 0)."
    )
    lines = [
        verdict,
        "",
        "| workers | mode | runs | collisions (sum) | rack violations (sum) | "
        "plans rejected (sum) | safety stops (mean) |",
        "|---|---|---|---|---|---|---|",
    ]
    for humans in humans_of(rows):
        for mode in modes_of(rows):
            cell = [r for r in done if r["humans"] == humans and r["mode"] == mode]
            if not cell:
                continue
            stops = Stat.of([float(r["safety_stops"]) for r in cell])
            assert stops is not None
            lines.append(
                f"| {humans} | {mode.upper()} | {len(cell)} | "
                f"{sum(int(r['collisions']) for r in cell)} | "
                f"{sum(int(r.get('rack_violations', 0)) for r in cell)} | "
                f"{sum(int(r.get('plans_rejected', 0)) for r in cell)} | {stops.text(1)} |"
            )
    colliding = [r for r in done if r["collisions"]]
    if colliding:
        lines += ["", "Runs with collisions:", ""]
        lines += [
            f"- `{r['site']}`: {r['collisions']} collision(s), record `{r['record']}`"
            for r in colliding
        ]
    return lines


def other_table(rows: list[dict[str, Any]]) -> list[str]:
    """The further measures of :data:`OTHER_METRICS`, mean ± std per worker count and mode."""
    lines = [
        "| measure |"
        + "".join(f" {h} / {m.upper()} |" for h in humans_of(rows) for m in modes_of(rows)),
        "|---|" + "---|" * (len(humans_of(rows)) * len(modes_of(rows))),
    ]
    for metric, label, decimals in OTHER_METRICS:
        cells = "".join(
            f" {_cell(stat(rows, h, m, metric), decimals, None)} |"
            for h in humans_of(rows)
            for m in modes_of(rows)
        )
        lines.append(f"| {label} |{cells}")
    return lines


def causes_table(rows: list[dict[str, Any]], key: str) -> list[str]:
    """Mean count per run of each cause in the ``key`` dicts (``replans_by_cause``)."""
    done = ok_rows(rows)
    causes = sorted({c for r in done for c in r.get(key, {})})
    if not causes:
        return ["(none)"]
    lines = [
        "| workers | mode |" + "".join(f" {c} |" for c in causes),
        "|---|---|" + "---|" * len(causes),
    ]
    for humans in humans_of(rows):
        for mode in modes_of(rows):
            cell = [r for r in done if r["humans"] == humans and r["mode"] == mode]
            if cell:
                means = [sum(r.get(key, {}).get(c, 0) for r in cell) / len(cell) for c in causes]
                lines.append(
                    f"| {humans} | {mode.upper()} |" + "".join(f" {v:.1f} |" for v in means)
                )
    return lines


def situations_table(rows: list[dict[str, Any]], least: float = 0.5) -> list[str]:
    """Mean encounters per run by situation (``encounters_by_situation``), one row per
    situation, most frequent first; situations under ``least`` in every column are summed
    into one ``other`` row."""
    done = ok_rows(rows)
    columns = [(h, m) for h in humans_of(rows) for m in modes_of(rows)]
    means: dict[str, list[float]] = {}
    for i, (humans, mode) in enumerate(columns):
        cell = [r for r in done if r["humans"] == humans and r["mode"] == mode]
        for r in cell:
            for situation, count in r.get("encounters_by_situation", {}).items():
                means.setdefault(situation, [0.0] * len(columns))[i] += count / len(cell)
    if not means:
        return ["(none)"]
    kept = {k: v for k, v in means.items() if max(v) >= least}
    other = [sum(v[i] for k, v in means.items() if k not in kept) for i in range(len(columns))]
    lines = [
        "| worker / robot |" + "".join(f" {h} / {m.upper()} |" for h, m in columns),
        "|---|" + "---|" * len(columns),
    ]
    for situation, values in sorted(kept.items(), key=lambda kv: (-sum(kv[1]), kv[0])):
        lines.append(f"| {situation} |" + "".join(f" {v:.1f} |" for v in values))
    if any(other):
        lines.append("| other |" + "".join(f" {v:.1f} |" for v in other))
    return lines


def _control(config: dict[str, Any]) -> str:
    """The control period, from ``steps_per_tick`` (absent before it existed: 1)."""
    steps = int(config.get("steps_per_tick", 1))
    if steps == 1:
        return " (every service acts every 100 ms world step)"
    return f" (the services act every {steps * 100} ms, every {steps} world steps of 100 ms)"


def _setup_lines(rows: list[dict[str, Any]], config: dict[str, Any]) -> list[str]:
    done = len(ok_rows(rows))
    lines = []
    if config:
        wall = (
            f"; wall time {config['wall_s'] / 60:.1f} min ({config.get('wall_s_per_run')} s "
            "per run, amortised)"
            if "wall_s" in config
            else ""
        )
        lines.append(
            f"{config.get('runs')} job sets per worker count (base seed {config.get('seed')}, "
            f"the same job sets in every mode), {config.get('duration_s'):g} s of sim time per "
            f"run, {config.get('robots')} robots, layout `{config.get('layout')}`, lockstep "
            f"clock{_control(config)}, {config.get('parallel')} runs at a time{wall}."
        )
    parts = config.get("parts") if config else None
    if parts:  # runs of several `aisle experiment` calls, put together
        lines.append(
            "Run in parts: "
            + "; ".join(
                f"{', '.join(p['modes'])} ({p['runs_total']} runs) in {p['wall_s'] / 60:.1f} min"
                for p in parts
            )
            + "."
        )
    lines.append(f"Runs completed: {done} of {len(rows)}.")
    durations = sorted({float(r["duration_s"]) for r in ok_rows(rows)})
    if durations and durations != [PAPER_DURATION_S]:
        lines.append(
            f"**Note:** runs of {', '.join(f'{d:g}' for d in durations)} s: the deliveries are "
            f"not comparable with the paper's {PAPER_DURATION_S:g} s runs (the rates are)."
        )
    no_hir = sorted(
        {r["mode"] for r in rows if r["mode"] in HIR_MODES and not r.get("hir_service")}
    )
    if no_hir:
        lines.append(
            f"**Warning:** the `hir` service did not run in the {', '.join(no_hir).upper()} "
            "runs (`aisle hir` was not available): those runs had no intention recognition."
        )
    return lines


def render_markdown(rows: list[dict[str, Any]], config: dict[str, Any] | None = None) -> str:
    """The text of ``report.md``."""
    config = config or {}
    expected_n = config.get("runs")
    failed = [r for r in rows if r.get("status") != "ok"]
    parts = [
        "# Experiment: NHIR vs SHIR vs PHIR",
        "",
        *_setup_lines(rows, config),
        "",
        "## Table I, ours beside the paper's",
        "",
        "Ours: mean ± sample standard deviation over the completed runs (n shown when a cell "
        "has fewer runs than planned). Paper: mean of ten 750 s runs on unique job sets.",
        "",
        *table_one(rows, expected_n),
        "",
        "## PHIR vs NHIR",
        "",
        "Relative change of the means, (PHIR - NHIR) / NHIR, over the job sets that completed "
        "in both modes (the job sets column). The paper's headline: human "
        "deliveries +28 % (one human) and +207 % (three), total +4 % and +29 %, encounters "
        "−91 % with one human.",
        "",
        *changes_table(rows),
        "",
        "## Does it reproduce the paper?",
        "",
        *verdict_lines(rows),
        "",
        *ours_sections(rows),
        "## Safety",
        "",
        *safety_section(rows),
        "",
        "## Other measures",
        "",
        "Mean ± std per worker count / mode. Plan latency: the fleet manager's nonzero "
        "replanning latencies (wall clock). HIR detection delay: from a worker leaving the plan "
        "to HIR's first deviating report; destination predicted: the share of deviations "
        "whose destination HIR predicted before the worker got there.",
        "",
        *other_table(rows),
        "",
        "### Fleet replans by cause (mean per run)",
        "",
        *causes_table(rows, "replans_by_cause"),
        "",
        "### Human replans by cause (mean per run)",
        "",
        *causes_table(rows, "human_replans_by_cause"),
        "",
        "### Encounters by situation (mean per run)",
        "",
        "What the worker / the robot were doing in the cycle before each encounter (a worker "
        "coming within safety region 1 of a robot); columns are workers / mode.",
        "",
        *situations_table(rows),
    ]
    if ok_rows(rows):
        parts += [
            "",
            "## Figures",
            "",
            "![Table I measures per mode](metrics.png)",
            "",
            "![Cumulative encounters over time](encounters_over_time.png)",
        ]
    if failed:
        parts += ["", "## Failed runs", ""]
        parts += [
            f"- `{r.get('site')}`: {r.get('error')} (record `{r.get('record')}`)" for r in failed
        ]
    return "\n".join(parts) + "\n"


# --------------------------------------------------------------------------------- figures


def plot_metrics(rows: list[dict[str, Any]], path: Path) -> Path:
    """Bars (mean, error bar ± std) per Table I metric and mode, a row per worker count with
    completed runs; the paper's values as dashed black marks."""
    humans, modes = humans_of(ok_rows(rows)), modes_of(rows)
    fig, axes = plt.subplots(
        len(humans),
        len(TABLE_METRICS),
        figsize=(3.3 * len(TABLE_METRICS), 3.0 * len(humans) + 0.6),
        squeeze=False,
    )
    x = np.arange(len(modes))
    for i, h in enumerate(humans):
        for j, (metric, label) in enumerate(TABLE_METRICS):
            ax = axes[i][j]
            stats = [stat(rows, h, m, metric) for m in modes]
            means = [s.mean if s else math.nan for s in stats]  # NaN: no bar
            errors = [(s.std or 0.0) if s else math.nan for s in stats]
            ax.bar(
                x,
                means,
                yerr=errors,
                capsize=4,
                color=[MODE_COLOURS.get(m, "#59a14f") for m in modes],
                edgecolor="black",
                linewidth=0.6,
            )
            decimals = DECIMALS.get(metric, 1)
            top = max([s.mean + (s.std or 0.0) for s in stats if s is not None] + [0.0])
            for k, m in enumerate(modes):
                paper = PAPER_TABLE.get(h, {}).get(metric, {}).get(m)
                if paper is not None:
                    ax.hlines(paper, k - 0.42, k + 0.42, colors="black", linestyles="--", lw=1.6)
                    top = max(top, paper)
                if stats[k] is None:
                    ax.text(k, 0, "no run", ha="center", va="bottom", fontsize=8, color="0.4")
                else:
                    ax.text(
                        k,
                        means[k] + errors[k],
                        f"{means[k]:.{decimals}f}",
                        ha="center",
                        va="bottom",
                        fontsize=8,
                    )
            ax.set_ylim(0, top * 1.2 if top > 0 else 1.0)
            ax.set_xticks(x, [m.upper() for m in modes])
            ax.set_title(f"{humans_label(h)}: {label}", fontsize=10)
            ax.grid(axis="y", alpha=0.3)
    fig.legend(
        handles=[
            plt.Line2D([], [], color="black", ls="--", lw=1.6, label="paper (Table I)"),
            plt.Rectangle((0, 0), 1, 1, fc="white", ec="black", label="ours: mean ± std"),
        ],
        loc="upper center",
        ncol=2,
        frameon=False,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _cumulative(times: Sequence[float], grid: np.ndarray) -> np.ndarray:
    return np.searchsorted(np.sort(np.asarray(times, dtype=float)), grid, side="right")


def plot_encounters(rows: list[dict[str, Any]], path: Path) -> Path:
    """Cumulative encounters over sim time, the mean per mode (band ± std), a panel per
    worker count with completed runs."""
    done = ok_rows(rows)
    humans, modes = humans_of(done), modes_of(rows)
    duration = max((float(r.get("duration_s", 0)) for r in done), default=1.0) or 1.0
    grid = np.linspace(0, duration, 200)
    fig, axes = plt.subplots(1, len(humans), figsize=(5.5 * len(humans), 4.0), squeeze=False)
    for ax, h in zip(axes[0], humans, strict=True):
        for mode in modes:
            curves = [
                _cumulative(r.get("encounter_times_s", []), grid)
                for r in done
                if r["humans"] == h and r["mode"] == mode
            ]
            if not curves:
                continue
            stack = np.asarray(curves, dtype=float)
            mean = stack.mean(axis=0)
            colour = MODE_COLOURS.get(mode, "#59a14f")
            ax.plot(grid, mean, color=colour, lw=2, label=f"{mode.upper()} (n={len(curves)})")
            if len(curves) > 1:
                std = stack.std(axis=0, ddof=1)
                ax.fill_between(grid, mean - std, mean + std, color=colour, alpha=0.18)
        ax.set_title(f"{humans_label(h)}: cumulative encounters", fontsize=10)
        ax.set_xlabel("sim time (s)")
        ax.set_ylabel("encounters (mean over runs)")
        ax.set_xlim(0, duration)
        ax.set_ylim(0, max(1.0, ax.get_ylim()[1]))
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(out: Path) -> Path:
    """Write ``OUT/report.md`` and its figures from ``OUT/runs.jsonl``; returns the report."""
    rows = load_runs(out)
    config_path = out / "experiment.json"
    config = json.loads(config_path.read_text()) if config_path.is_file() else {}
    if ok_rows(rows):
        plot_metrics(rows, out / "metrics.png")
        plot_encounters(rows, out / "encounters_over_time.png")
    report = out / "report.md"
    report.write_text(render_markdown(rows, config))
    return report
