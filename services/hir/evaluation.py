"""Goal prediction on real walking data against the fraction of the walk observed.

Protocol (a) of ``data/README.md``: tracks are split into goal-directed segments
(:func:`services.hir.datasets.segment_trajectories`), every predictor sees the first
``ceil(phi * T)`` points of a segment of ``T`` points, ``phi = 0.1 .. 0.9``, and returns a
distribution over the scene's goals. Every predictor is causal, so one pass over a segment
gives the distribution after each prefix.

Predictors
----------
``hmm``
    :class:`~services.hir.estimator.IntentionEstimator` as shipped (forward filter,
    ``exp(kappa * o)`` emission, ``alpha = 0.823``, 32 alternatives, 0.25 m update step) with
    the goals as its states (no worker path, so no original-goal state); ``kappa`` is tuned.
``hmm_paper``
    The same with the paper's literal choices: online Viterbi (max-product) and ``tanh(o)``;
    nothing tuned.
``uniform``
    ``1/G``.
``prior``
    Goal frequencies of the training segments (add-one smoothed).
``heading``
    Nearest goal by heading: ``p(g) ∝ exp(kappa cos theta_g)``, ``theta_g`` the angle between
    the last 1 s of motion and the direction to goal ``g`` (uniform under 5 cm of motion);
    ``kappa`` is tuned.
``bayes``
    Cost difference (Ramírez & Geffner; Dragan & Srinivasa):
    ``p(g | x_1..t) ∝ exp(-beta (C(x_1..t) + C*(x_t, g) - C*(x_1, g)))``; ``C(x_1..t)`` is
    the same for every goal and cancels. ``C*`` is the map-aware distance through the grid graph
    when an obstacle map is given, the Euclidean distance otherwise; ``beta`` is tuned.

Map
---
The HMM needs a graph: the free cells of the ``--obstacles`` grid (text format of
:mod:`services.hir.datasets`), else an all-free grid over the bounding box of the tracks and
goals plus 1 m (``cell_size``, default 0.5 m); only its largest 4-connected free component is
kept. It is a :class:`~services.hir.estimator.GridGraph` with the library defaults (16
neighbours, positions associated with the nodes seen within 3 cells). Goals snap to the node
of their cell (the nearest node if that cell is not free).

Split and tuning
----------------
Leave-one-run-out when the tracks carry two or more runs; otherwise ``folds`` (default 5)
contiguous blocks of segments ordered by start time (so people walking together share a
fold). For every held-out fold, each tuned parameter is the grid value with the lowest mean
negative log-likelihood (over all ``phi``) on the other folds; the held-out predictions of
all folds are pooled for the figures. The chosen values are reported per fold.

Metrics (per ``phi``)
---------------------
``accuracy``: top-1, ties shared (a tie of ``k`` goals including the true one scores
``1/k``); ``top2_accuracy``; ``nll``: ``-ln max(p_true, 1e-6)``; ``commit_fraction``: the
share of segments whose argmax is the true goal, uniquely, from some prefix of at most
``ceil(phi * T)`` points to the end of the segment (committed "for good"). 95 % confidence
intervals by bootstrap over segments (1000 resamples). The ``commit`` summary also gives the
median commit point as a fraction of ``T`` and in metres of walk left before arrival.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from services.hir.datasets import (
    OccupancyGrid,
    Segment,
    Trajectory,
    segment_trajectories,
)
from services.hir.estimator import GoalFilter, IntentionEstimator, RoadGraph

PHIS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
"""Observed fractions of a segment."""
NLL_FLOOR = 1e-6
"""Probabilities are floored here before taking the log."""
HEADING_WINDOW_S = 1.0
HEADING_MIN_MOTION_M = 0.05
HMM_SHARPNESS_GRID = (1.0, 2.0, 4.0, 6.0, 8.0, 12.0, 16.0)
HEADING_KAPPA_GRID = (0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0)
BAYES_BETA_GRID = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
PREDICTORS = ("hmm", "hmm_paper", "uniform", "prior", "heading", "bayes")
"""Predictor names, in the order of the results and the figure."""


@dataclass(frozen=True, slots=True)
class EvalConfig:
    """Options of one evaluation (see the module docstring)."""

    goal_radius: float = 1.0
    end_radius: float | None = None
    min_points: int = 8
    min_length_m: float = 3.0
    cell_size: float = 0.5
    folds: int = 5
    bootstrap: int = 1000
    seed: int = 0


class Scene:
    """The goals and the map the predictors work on."""

    def __init__(
        self,
        goals: dict[str, tuple[float, float]],
        grid: OccupancyGrid,
        *,
        map_aware: bool,
    ) -> None:
        self.goal_names = list(goals)
        self.goal_xy = np.array([goals[g] for g in self.goal_names])
        self.map_aware = map_aware
        labels, count = ndimage.label(grid.free)
        if count == 0:
            raise ValueError("the map has no free cell")
        largest = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
        self.graph = RoadGraph.from_grid(labels == largest, grid.cell_size, grid.origin)
        self.goal_nodes = [self.graph.nearest_node(x, y) for x, y in self.goal_xy]
        self.goal_index = np.array([self.graph.index[n] for n in self.goal_nodes])

    def costs(self, points: np.ndarray) -> np.ndarray:
        """``(k, G)`` distances from points to the goals: map-aware or Euclidean."""
        if self.map_aware:
            return self.graph.travel_distances(points, self.goal_index)
        return np.hypot(*(points[:, None, :] - self.goal_xy[None]).transpose(2, 0, 1))


# --------------------------------------------------------------------------- predictors

Sequences = list[np.ndarray]
"""Per segment, the ``(T, G)`` distributions after each prefix of 1..T points."""


def hmm_observations(scene: Scene, segment: Segment) -> tuple[np.ndarray, np.ndarray]:
    """The estimator's observations on a segment: point indices and ``(n, G)`` vectors."""
    estimator = IntentionEstimator(scene.graph, scene.goal_nodes)
    indices, vectors = [], []
    for k, (x, y) in enumerate(segment.xy):
        observation = estimator.observe(float(x), float(y))
        if observation is not None:
            indices.append(k)
            vectors.append(observation)
    goals = len(scene.goal_nodes)
    return np.array(indices, dtype=int), np.array(vectors).reshape(-1, goals)


def hmm_sequence(
    observations: tuple[np.ndarray, np.ndarray], length: int, make_filter: Callable[[], GoalFilter]
) -> np.ndarray:
    """Beliefs after each prefix, from precomputed observations."""
    indices, vectors = observations
    hmm = make_filter()
    beliefs = [hmm.belief.copy()]
    for vector in vectors:
        hmm.step(vector)
        beliefs.append(hmm.belief.copy())
    # belief after k+1 points = after the observations made at points 0..k
    made = np.searchsorted(indices, np.arange(length), side="right")
    return np.array(beliefs)[made]


def heading_sequence(scene: Scene, segment: Segment, kappa: float) -> np.ndarray:
    """``p(g) ∝ exp(kappa cos theta_g)`` over the last second of motion."""
    goals = len(scene.goal_names)
    out = np.full((len(segment.t), goals), 1.0 / goals)
    first = np.searchsorted(segment.t, segment.t - HEADING_WINDOW_S - 1e-9)
    motion = segment.xy - segment.xy[first]
    speed = np.hypot(*motion.T)
    to_goal = scene.goal_xy[None] - segment.xy[:, None, :]
    reach = np.hypot(*to_goal.transpose(2, 0, 1))
    moving = speed >= HEADING_MIN_MOTION_M
    cos = np.einsum("kj,kgj->kg", motion, to_goal) / np.maximum(speed[:, None] * reach, 1e-12)
    logits = kappa * cos[moving]
    out[moving] = _softmax(logits)
    return out


def bayes_sequence(costs: np.ndarray, beta: float) -> np.ndarray:
    """``p ∝ exp(-beta (C*(x_t, g) - C*(x_1, g)))`` from ``(T, G)`` costs to go."""
    return _softmax(-beta * (costs - costs[0]))


def _softmax(logits: np.ndarray) -> np.ndarray:
    finite = np.where(np.isfinite(logits), logits, -np.inf)
    shifted = np.exp(finite - finite.max(axis=1, keepdims=True))
    return shifted / shifted.sum(axis=1, keepdims=True)


def candidate_sequences(
    scene: Scene, segments: Sequence[Segment]
) -> dict[str, dict[Any, Sequences]]:
    """Every predictor's sequences for every candidate parameter (``prior`` excluded)."""
    goals = len(scene.goal_names)
    observations = [hmm_observations(scene, s) for s in segments]
    lengths = [len(s.t) for s in segments]
    costs = [scene.costs(s.xy) for s in segments]

    def hmm_runs(**options: Any) -> Sequences:
        return [
            hmm_sequence(obs, n, lambda: GoalFilter(goals, **options))
            for obs, n in zip(observations, lengths, strict=True)
        ]

    return {
        "hmm": {k: hmm_runs(sharpness=k) for k in HMM_SHARPNESS_GRID},
        "hmm_paper": {None: hmm_runs(emission="tanh", method="viterbi")},
        "uniform": {None: [np.full((n, goals), 1.0 / goals) for n in lengths]},
        "heading": {
            k: [heading_sequence(scene, s, k) for s in segments] for k in HEADING_KAPPA_GRID
        },
        "bayes": {b: [bayes_sequence(c, b) for c in costs] for b in BAYES_BETA_GRID},
    }


# --------------------------------------------------------------------------- metrics


def prefix_rows(length: int) -> np.ndarray:
    """Row of each ``phi`` in a ``(T, G)`` sequence: ``ceil(phi * T) - 1``."""
    return np.array([max(1, math.ceil(round(phi * length, 9))) - 1 for phi in PHIS])


def segment_scores(sequence: np.ndarray, label: int) -> dict[str, np.ndarray]:
    """Per-``phi`` scores of one segment, and its commit point (points observed, or inf)."""
    rows = sequence[prefix_rows(len(sequence))]
    true = rows[:, label]
    best = rows.max(axis=1)
    ties = (rows >= best[:, None] - 1e-12).sum(axis=1)
    at_top = true >= best - 1e-12
    second = np.sort(rows, axis=1)[:, -2]
    unique_top = sequence[:, label] > np.delete(sequence, label, axis=1).max(axis=1)
    # points observed when the argmax became the true goal for good (inf: it never did)
    wrong = np.flatnonzero(~unique_top)
    commit = float(wrong[-1] + 2) if wrong.size else 1.0
    if not unique_top[-1]:
        commit = math.inf
    return {
        "accuracy": np.where(at_top, 1.0 / ties, 0.0),
        "top2": (true >= second - 1e-12).astype(float),
        "nll": -np.log(np.maximum(true, NLL_FLOOR)),
        "committed": (commit <= prefix_rows(len(sequence)) + 1).astype(float),
        "commit_point": np.array([commit]),
    }


def summarise(
    sequences: Sequences, segments: Sequence[Segment], labels: np.ndarray, config: EvalConfig
) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """Per-``phi`` metrics with bootstrap CIs, and the commit summary."""
    scores = [segment_scores(s, int(y)) for s, y in zip(sequences, labels, strict=True)]
    stacked = {key: np.array([s[key] for s in scores]) for key in scores[0]}
    rng = np.random.default_rng(config.seed)
    resample = rng.integers(0, len(scores), size=(config.bootstrap, len(scores)))
    per_phi: dict[str, dict[str, Any]] = {}
    for column, phi in enumerate(PHIS):
        entry: dict[str, Any] = {}
        for name, key in (
            ("accuracy", "accuracy"),
            ("top2_accuracy", "top2"),
            ("nll", "nll"),
            ("commit_fraction", "committed"),
        ):
            values = stacked[key][:, column]
            boot = values[resample].mean(axis=1)
            entry[name] = round(float(values.mean()), 4)
            if name != "top2_accuracy":
                low, high = np.percentile(boot, [2.5, 97.5])
                entry[f"{name}_ci"] = [round(float(low), 4), round(float(high), 4)]
        per_phi[f"{phi:.1f}"] = entry
    points = stacked["commit_point"][:, 0]
    committed = np.isfinite(points)
    fractions = points[committed] / np.array([len(s.t) for s in segments])[committed]
    left = [
        _walked(segment.xy[int(point) - 1 :])
        for segment, point in zip(segments, points, strict=True)
        if math.isfinite(point)
    ]
    commit = {
        "committed_share": round(float(committed.mean()), 4),
        "median_fraction": round(float(np.median(fractions)), 4) if committed.any() else None,
        "median_metres_before_arrival": round(float(np.median(left)), 3) if left else None,
    }
    return per_phi, commit


def _walked(xy: np.ndarray) -> float:
    return float(np.hypot(*np.diff(xy, axis=0).T).sum())


def mean_nll(sequences: Sequences, labels: np.ndarray, members: np.ndarray) -> float:
    """Mean NLL over ``phi`` and the ``members`` segments (the tuning objective)."""
    values = [
        -np.log(np.maximum(sequences[i][prefix_rows(len(sequences[i])), labels[i]], NLL_FLOOR))
        for i in members
    ]
    return float(np.mean(values))


def _best_parameter(options: dict[Any, Sequences], labels: np.ndarray, train: np.ndarray) -> Any:
    """The candidate parameter with the lowest training NLL (the first on ties)."""
    scored = {key: mean_nll(sequences, labels, train) for key, sequences in options.items()}
    return min(scored, key=scored.__getitem__)


# --------------------------------------------------------------------------- split


def make_folds(segments: Sequence[Segment], folds: int) -> tuple[str, list[np.ndarray]]:
    """Leave-one-run-out with two runs or more, else contiguous time blocks."""
    runs = sorted({s.run for s in segments})
    if len(runs) >= 2:
        return "leave-one-run-out", [
            np.array([i for i, s in enumerate(segments) if s.run == run]) for run in runs
        ]
    order = np.argsort([s.t[0] for s in segments], kind="stable")
    count = max(2, min(folds, len(segments)))
    return f"{count} contiguous time blocks", [np.sort(b) for b in np.array_split(order, count)]


# --------------------------------------------------------------------------- run


def evaluate(
    trajectories: Sequence[Trajectory],
    goals: dict[str, tuple[float, float]],
    obstacles: OccupancyGrid | None,
    config: EvalConfig,
) -> dict[str, Any]:
    """The whole evaluation; returns the ``results.json`` document."""
    started = time.perf_counter()
    segments, stats = segment_trajectories(
        trajectories,
        goals,
        goal_radius=config.goal_radius,
        end_radius=config.end_radius,
        min_points=config.min_points,
        min_length_m=config.min_length_m,
    )
    if len(goals) < 2:
        raise ValueError("goal prediction needs at least 2 goals")
    if len(segments) < 2:
        raise ValueError(f"only {len(segments)} goal-directed segment(s); need at least 2")
    if obstacles is None:
        points = np.vstack([t.xy for t in trajectories] + [np.array(list(goals.values()))])
        grid = OccupancyGrid.open_space(points, config.cell_size)
    else:
        grid = obstacles
    scene = Scene(goals, grid, map_aware=obstacles is not None)
    names = scene.goal_names
    labels = np.array([names.index(s.label) for s in segments])
    split, folds = make_folds(segments, config.folds)
    candidates = candidate_sequences(scene, segments)
    pooled: dict[str, Sequences] = {name: [np.empty(0)] * len(segments) for name in PREDICTORS}
    chosen: dict[str, list[Any]] = {name: [] for name in candidates}
    everyone = np.arange(len(segments))
    for held_out in folds:
        train = np.setdiff1d(everyone, held_out)
        for name, options in candidates.items():
            best = _best_parameter(options, labels, train)
            chosen[name].append(best)
            for i in held_out:
                pooled[name][i] = options[best][i]
        counts = np.bincount(labels[train], minlength=len(names)) + 1.0
        for i in held_out:
            pooled["prior"][i] = np.tile(counts / counts.sum(), (len(segments[i].t), 1))
    estimators, commit = {}, {}
    for name in PREDICTORS:
        estimators[name], commit[name] = summarise(pooled[name], segments, labels, config)
    return {
        "segments": len(segments),
        "estimators": estimators,
        "commit": commit,
        "parameters": {
            "hmm": {"sharpness": chosen["hmm"]},
            "heading": {"kappa": chosen["heading"]},
            "bayes": {"beta": chosen["bayes"]},
        },
        "split": {"kind": split, "fold_sizes": [len(f) for f in folds]},
        "segmentation": {**stats.as_dict(), "config": _segmentation_config(config)},
        "map": {
            "kind": "obstacle grid" if obstacles is not None else "open grid over the data",
            "cell_size": grid.cell_size,
            "nodes": len(scene.graph.ids),
            "edges": len(scene.graph.lengths),
            "map_aware_bayes": scene.map_aware,
        },
        "goals": {name: list(goals[name]) for name in names},
        "phis": list(PHIS),
        "runtime_s": round(time.perf_counter() - started, 1),
    }


def _segmentation_config(config: EvalConfig) -> dict[str, Any]:
    return {
        "goal_radius": config.goal_radius,
        "end_radius": config.goal_radius if config.end_radius is None else config.end_radius,
        "min_points": config.min_points,
        "min_length_m": config.min_length_m,
    }


def write_results(results: dict[str, Any], out: str | Path, title: str) -> tuple[Path, Path]:
    """Write ``results.json`` and ``results.png`` into ``out``."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    json_path, png_path = folder / "results.json", folder / "results.png"
    json_path.write_text(json.dumps(results, indent=1) + "\n")
    plot_results(results, png_path, title)
    return json_path, png_path


def plot_results(results: dict[str, Any], path: Path, title: str) -> None:
    """Accuracy, NLL and commit share against ``phi``, with 95 % bootstrap bands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (
        ("accuracy", "top-1 accuracy"),
        ("nll", "negative log-likelihood (nats)"),
        ("commit_fraction", "share committed to the true goal for good"),
    )
    styles = {  # colour, marker, line width, line style
        "hmm": ("tab:red", "o", 2.4, "-"),
        "hmm_paper": ("tab:orange", "s", 1.6, "-"),
        "bayes": ("tab:blue", "^", 1.6, "-"),
        "heading": ("tab:green", "v", 1.6, "-"),
        "prior": ("tab:purple", "D", 1.2, "--"),
        "uniform": ("tab:gray", "x", 1.2, ":"),
    }
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.2), constrained_layout=True)
    phis = np.array(results["phis"])
    for axis, (metric, label) in zip(axes, panels, strict=True):
        for name, per_phi in results["estimators"].items():
            color, marker, width, style = styles[name]
            rows = [per_phi[f"{phi:.1f}"] for phi in phis]
            values = np.array([r[metric] for r in rows])
            low, high = np.array([r[f"{metric}_ci"] for r in rows]).T
            axis.fill_between(phis, low, high, color=color, alpha=0.15, linewidth=0)
            axis.plot(
                phis, values, color=color, marker=marker, lw=width, ls=style, ms=5, label=name
            )
        axis.set_xlabel("fraction of the segment observed (φ)")
        axis.set_ylabel(label)
        axis.set_xticks(phis)
        axis.grid(alpha=0.3)
        if metric != "nll":
            axis.set_ylim(-0.02, 1.02)
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside lower center", ncol=len(names), fontsize=10)
    split = results["split"]["kind"]
    fig.suptitle(f"{title}: {results['segments']} segments, {split}; bands: 95 % bootstrap CI")
    fig.savefig(path, dpi=110)
    plt.close(fig)
