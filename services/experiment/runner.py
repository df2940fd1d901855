"""Run the paper's experiment: every (mode, humans, run) combination, in lockstep, over one router.

For each humans count the job sets are generated once (:func:`generate_job_sets`, base seed
``seed``) and saved under ``OUT/scenarios/``; every mode runs on the same job sets. Each run is
its own site (``exp-<mode>-h<humans>-r<run>``) on the one router the runner starts: the
participants (``fleet``, ``hap --hir-mode MODE`` and, for shir / phir, ``hir`` in that mode
when the command exists, see :func:`hir_mode_flag`) first, then ``sim --clock lockstep
--wait-for ...`` (which waits for their liveliness tokens before its first tick and exits
when the scenario's duration is reached). The participants are then stopped (SIGTERM to each
process group, SIGKILL after a grace period), the record ``OUT/records/<site>.jsonl`` is
measured (:mod:`.metrics`) and the results rewritten: ``OUT/runs.jsonl``, ``OUT/runs.csv``.

A run fails when a process exits with an error or a participant dies before the simulator
finishes, when it exceeds its wall-clock limit or when its record stops growing; the failure is
printed with the last log lines (``OUT/logs/<site>/<service>.log``), written to the outputs
with ``status: failed`` and the experiment goes on. A progress line on stderr shows the runs
done, the sim time of the running runs and an estimate of the time left.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import resource
import signal
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any, TextIO

from services.common.errors import AisleError, ConfigError
from services.common.net import free_port, wait_for_port

PAPER_MODES = ("nhir", "shir", "phir")
"""The paper's modes, in its column order."""
OUR_MODES = {
    "phir-near": ["--interrupt", "near"],
    "phir-partial": ["--evasion", "partial"],
    "phir-near-partial": ["--interrupt", "near", "--evasion", "partial"],
}
"""Our modes: PHIR with one change each, as ``aisle hap`` options. ``phir-near`` interrupts
only the robots near the worker and their path rather than every robot of the warehouse;
``phir-partial`` plans the worker around the robots that cannot evade rather than having
the worker wait for them (see :meth:`services.hap.planner.HumanAwarePlanner._evade`);
``phir-near-partial`` does both."""
MODES = (*PAPER_MODES, *OUR_MODES)
"""Every mode: the paper's, then ours."""
HIR_MODES = frozenset({"shir", "phir", *OUR_MODES})
"""Modes in which the ``hir`` service runs."""


def hap_args(mode: str) -> list[str]:
    """The ``aisle hap`` options of a mode."""
    if mode in OUR_MODES:
        return ["--hir-mode", "phir", *OUR_MODES[mode]]
    return ["--hir-mode", mode]


def hir_mode(mode: str) -> str:
    """The ``aisle hir`` mode of a mode that runs HIR."""
    return "phir" if mode in OUR_MODES else mode


GRACE_S = 3.0
"""How long a stopped process may take to exit before it is killed."""
TAIL_LINES = 12
"""Log lines shown per service when a run fails."""
LEADING_COLUMNS = (
    "mode",
    "humans",
    "run",
    "seed",
    "status",
    "robot_deliveries",
    "human_deliveries",
    "total_deliveries",
    "encounters_per_min",
    "collisions",
)
"""The first columns of ``runs.csv``, in this order; the others follow sorted."""


@dataclass(frozen=True, slots=True)
class ExperimentConfig:
    """What to run. ``run_timeout_s`` None means ``600 + 4 * duration_s`` wall seconds."""

    out: Path
    modes: tuple[str, ...] = MODES
    humans: tuple[int, ...] = (1, 3)
    runs: int = 10
    duration_s: float = 750.0
    seed: int = 0
    robots: int = 20
    parallel: int = 4
    layout: str = "default"
    run_timeout_s: float | None = None
    stall_timeout_s: float = 180.0
    steps_per_tick: int = 2
    """World steps (100 ms) per clock tick: the services plan and act at 5 Hz over 10 Hz
    physics (see :mod:`services.sim.service`); 1 runs everything at 10 Hz, at about 1.3
    times the CPU."""

    def validate(self) -> None:
        """Raise ConfigError for values the runner cannot use."""
        unknown = [m for m in self.modes if m not in MODES]
        if unknown or not self.modes:
            raise ConfigError(f"experiment: modes must be among {list(MODES)}, got {unknown}")
        if not self.humans or any(h < 0 for h in self.humans):
            raise ConfigError("experiment: --humans must list counts >= 0")
        if self.runs < 1 or self.parallel < 1 or self.robots < 0 or self.duration_s <= 0:
            raise ConfigError(
                "experiment: need --runs >= 1, --parallel >= 1, --robots >= 0, --duration > 0"
            )
        if not 1 <= self.steps_per_tick <= 100:
            raise ConfigError("experiment: --steps-per-tick must be 1 to 100")

    @property
    def wall_limit_s(self) -> float:
        """The wall-clock limit of one run."""
        return self.run_timeout_s or 600.0 + 4.0 * self.duration_s


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One run: a mode on one job set; ``run`` counts from 1, ``seed`` is the job set's."""

    mode: str
    humans: int
    run: int
    seed: int
    scenario: Path

    @property
    def site(self) -> str:
        """The run's site key chunk."""
        return f"exp-{self.mode}-h{self.humans}-r{self.run:02d}"


@dataclass
class _Process:
    """A child process of a run with its log file."""

    name: str
    proc: subprocess.Popen[bytes]
    log: Path
    handle: IO[bytes]


@dataclass
class _Active:
    """A run that is going on."""

    spec: RunSpec
    record: Path
    processes: list[_Process]
    with_hir: bool
    started: float = field(default_factory=time.monotonic)
    sim_ms: int = 0
    last_growth: float = field(default_factory=time.monotonic)
    record_size: int = 0

    @property
    def sim(self) -> _Process:
        return self.processes[-1]

    @property
    def participants(self) -> list[_Process]:
        return self.processes[:-1]


def aisle_argv(*args: str) -> list[str]:
    """The command line of ``aisle <args>`` with this interpreter."""
    return [sys.executable, "-m", "services.cli", *args]


def hir_mode_flag() -> str | None:
    """The option that sets ``aisle hir``'s mode, or None when there is no ``hir`` command.

    ``--hir-mode`` when its help lists one (``--mode`` is also the bus's zenoh session mode),
    else ``--mode``.
    """
    result = subprocess.run(
        aisle_argv("hir", "--help"),
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
        check=False,
    )
    if result.returncode != 0:
        return None
    return "--hir-mode" if "--hir-mode" in result.stdout else "--mode"


def plan_runs(config: ExperimentConfig) -> list[RunSpec]:
    """Generate and save the job sets; the runs in order (humans, run, mode)."""
    from services.common.layout import load_layout
    from services.sim.scenario import generate_job_sets, save_scenario, validate_scenario

    layout = load_layout(config.layout)
    folder = config.out / "scenarios"
    folder.mkdir(parents=True, exist_ok=True)
    specs: list[RunSpec] = []
    for humans in config.humans:
        job_sets = generate_job_sets(
            layout,
            config.seed,
            config.runs,
            robots=config.robots,
            humans=humans,
            duration_s=config.duration_s,
            assignments_per_human=max(30, int(config.duration_s / 20)),
            layout_ref=config.layout,
        )
        for run, scenario in enumerate(job_sets, 1):
            validate_scenario(scenario, layout)
            path = save_scenario(scenario, folder / f"h{humans}-r{run:02d}.json")
            specs.extend(RunSpec(m, humans, run, scenario.seed, path) for m in config.modes)
    return specs


def _signal_group(proc: subprocess.Popen[bytes], sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)


def stop_processes(procs: list[subprocess.Popen[bytes]], grace_s: float = GRACE_S) -> None:
    """SIGTERM each process group, wait up to ``grace_s`` in all, then SIGKILL every group."""
    for proc in procs:
        if proc.poll() is None:
            _signal_group(proc, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for proc in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        _signal_group(proc, signal.SIGKILL)  # a service's own children must not outlive it
        proc.wait()


def _spawn(argv: list[str], log: Path) -> tuple[subprocess.Popen[bytes], IO[bytes]]:
    log.parent.mkdir(parents=True, exist_ok=True)
    handle = log.open("wb")
    proc = subprocess.Popen(
        argv,
        stdout=handle,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    return proc, handle


def _tail(path: Path, lines: int = TAIL_LINES) -> list[str]:
    try:
        with path.open(errors="replace") as handle:
            return [line.rstrip("\n") for line in deque(handle, maxlen=lines)]
    except OSError:
        return []


def _last_t_ms(path: Path, window: int = 65536) -> int:
    """The ``t`` of the last complete cycle line of a record being written (0 if none)."""
    try:
        with path.open("rb") as handle:
            start = max(0, handle.seek(0, os.SEEK_END) - window)
            handle.seek(start)
            lines = handle.read().split(b"\n")[:-1]  # the last piece is not complete yet
    except OSError:
        return 0
    for line in reversed(lines[1:] if start else lines):  # nor is the first, mid-file
        with contextlib.suppress(ValueError):
            return int(json.loads(line).get("t", 0))
    return 0


def _duration(seconds: float) -> str:
    seconds = max(0, int(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}h{rest // 60:02d}m" if hours else f"{rest // 60}m{rest % 60:02d}s"


class Progress:
    """The progress line on stderr: redrawn in place on a terminal, a line every 15 s if not."""

    def __init__(self, total: int, sim_s_per_run: float, stream: TextIO = sys.stderr) -> None:
        self.total, self.sim_s_per_run, self.stream = total, sim_s_per_run, stream
        self.tty = stream.isatty()
        self.started = time.monotonic()
        self.last_print = 0.0
        self.width = 0

    def line(self, done: int, active: list[_Active]) -> str:
        """runs done / total, the sim time of every running run, elapsed and ETA."""
        elapsed = time.monotonic() - self.started
        sim_done = done * self.sim_s_per_run + sum(a.sim_ms / 1000 for a in active)
        left = self.total * self.sim_s_per_run - sim_done
        eta = _duration(left * elapsed / sim_done) if sim_done > 0 else "?"
        running = ", ".join(
            f"{a.spec.site} {a.sim_ms / 1000:.0f}/{self.sim_s_per_run:.0f}s" for a in active
        )
        return (
            f"experiment: {done}/{self.total} runs done | {running or 'none running'} | "
            f"elapsed {_duration(elapsed)}, ETA {eta}"
        )

    def update(self, done: int, active: list[_Active], force: bool = False) -> None:
        """Redraw the line (a terminal) or print it (every 15 s, or when ``force``)."""
        now = time.monotonic()
        text = self.line(done, active)
        if self.tty:
            self.stream.write("\r" + text.ljust(self.width))
            self.width = len(text)
        elif force or now - self.last_print >= 15.0:
            self.stream.write(text + "\n")
        else:
            return
        self.last_print = now
        self.stream.flush()

    def message(self, text: str) -> None:
        """A message of its own, on a fresh line."""
        if self.tty and self.width:
            self.stream.write("\r" + " " * self.width + "\r")
            self.width = 0
        self.stream.write(text + "\n")
        self.stream.flush()


def _terminate_on_sigterm() -> Callable[[], None]:
    """Turn SIGTERM into KeyboardInterrupt (so cleanup runs); returns the undo function."""

    def raise_interrupt(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, raise_interrupt)
    return lambda: signal.signal(signal.SIGTERM, previous)


class ExperimentRunner:
    """Runs the planned runs ``config.parallel`` at a time and keeps the outputs up to date."""

    def __init__(
        self,
        config: ExperimentConfig,
        specs: list[RunSpec],
        *,
        hir_mode_flag: str | None,
        stream: TextIO,
    ) -> None:
        from services.common.layout import load_layout

        self.config, self.specs, self.hir_mode_flag = config, specs, hir_mode_flag
        layout = load_layout(config.layout)
        self.positions = {n: (node.x, node.y) for n, node in layout.nodes.items()}
        self.progress = Progress(len(specs), config.duration_s, stream)
        self.endpoint = ""
        self.rows: list[dict[str, Any]] = []

    # processes --------------------------------------------------------------------------
    def _start(self, spec: RunSpec) -> _Active:
        out, site = self.config.out, spec.site
        logs = out / "logs" / site
        record = out / "records" / f"{site}.jsonl"
        record.parent.mkdir(parents=True, exist_ok=True)
        hir_flag = self.hir_mode_flag if spec.mode in HIR_MODES else None
        bus = ["--connect", self.endpoint, "--site", site]
        commands = [
            ("fleet", aisle_argv("fleet", *bus, "--layout", self.config.layout)),
            (
                "hap",
                aisle_argv("hap", *bus, "--layout", self.config.layout, *hap_args(spec.mode)),
            ),
        ]
        if hir_flag:
            commands.append(("hir", aisle_argv("hir", *bus, hir_flag, hir_mode(spec.mode))))
        wait_for = ",".join(name for name, _argv in commands)
        commands.append(
            (
                "sim",
                aisle_argv(
                    "sim",
                    *bus,
                    "--clock",
                    "lockstep",
                    "--scenario",
                    str(spec.scenario),
                    "--human-plans",
                    "hap",
                    "--wait-for",
                    wait_for,
                    "--steps-per-tick",
                    str(self.config.steps_per_tick),
                    "--record",
                    str(record),
                ),
            )
        )
        processes = []
        for name, argv in commands:
            proc, handle = _spawn(argv, logs / f"{name}.log")
            processes.append(_Process(name, proc, logs / f"{name}.log", handle))
        return _Active(spec, record, processes, with_hir=hir_flag is not None)

    def _problem(self, run: _Active) -> str | None:
        """Why a running run has failed, or None while it is fine (or has just finished)."""
        now = time.monotonic()
        for proc in run.participants:
            code = proc.proc.poll()
            if code is not None:
                return f"{proc.name} exited with code {code} before the simulator finished"
        if now - run.started > self.config.wall_limit_s:
            return f"timeout: still running after {self.config.wall_limit_s:.0f} s of wall time"
        if now - run.last_growth > self.config.stall_timeout_s:
            return (
                f"stuck: the record has not grown for {self.config.stall_timeout_s:.0f} s "
                f"(sim time {run.sim_ms / 1000:g} s)"
            )
        return None

    def _watch(self, run: _Active) -> None:
        """Follow the run's record: its sim time, and when it last grew."""
        with contextlib.suppress(OSError):
            size = run.record.stat().st_size
            if size != run.record_size:
                run.record_size, run.last_growth = size, time.monotonic()
                run.sim_ms = _last_t_ms(run.record)

    def _finish(self, run: _Active, problem: str | None) -> dict[str, Any]:
        """Stop the run's processes and measure it; its result row."""
        from services.experiment.metrics import MetricsError, record_metrics

        stop_processes([p.proc for p in reversed(run.processes)])
        for proc in run.processes:
            proc.handle.close()
        code = run.sim.proc.returncode
        if problem is None and code != 0:
            problem = f"sim exited with code {code}"
        spec = run.spec
        row: dict[str, Any] = {
            "mode": spec.mode,
            "humans": spec.humans,
            "run": spec.run,
            "seed": spec.seed,
            "site": spec.site,
            "record": str(run.record),
            "scenario": str(spec.scenario),
            "hir_service": run.with_hir,
            "wall_s": round(time.monotonic() - run.started, 1),
        }
        if problem is None:
            try:
                row.update(record_metrics(run.record, self.positions))
            except (MetricsError, OSError, ValueError) as exc:
                problem = f"record {run.record}: {exc}"
        if problem is not None:
            row.update(status="failed", error=problem)
            lines = [f"run {spec.site} FAILED: {problem} (record {run.record})"]
            for proc in run.processes:
                lines.append(f"  last lines of {proc.log}:")
                lines.extend(f"    {line}" for line in _tail(proc.log))
            self.progress.message("\n".join(lines))
        else:
            row["status"] = "ok"
            if row["collisions"]:
                self.progress.message(
                    f"run {spec.site}: {row['collisions']} collision(s); record {run.record}"
                )
        return row

    # the loop ---------------------------------------------------------------------------
    def run(self) -> list[dict[str, Any]]:
        """Run every spec; returns the result rows (also written to the outputs)."""
        config = self.config
        port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        router_proc, router_log = _spawn(
            aisle_argv("router", "--listen", self.endpoint), config.out / "logs" / "router.log"
        )
        queue, active = list(self.specs), []
        restore = _terminate_on_sigterm()
        try:
            _wait_for_port(port, router_proc)
            while queue or active:
                if router_proc.poll() is not None:
                    raise AisleError(
                        f"experiment: the router exited with code {router_proc.returncode}; "
                        f"see {config.out / 'logs' / 'router.log'}"
                    )
                while queue and len(active) < config.parallel:
                    active.append(self._start(queue.pop(0)))
                for run in list(active):
                    self._watch(run)
                    problem = self._problem(run)
                    if problem is None and run.sim.proc.poll() is None:
                        continue
                    active.remove(run)
                    self.rows.append(self._finish(run, problem))
                    write_results(config.out, self.rows)
                    self.progress.update(len(self.rows), active, force=True)
                self.progress.update(len(self.rows), active)
                time.sleep(0.25)
        finally:
            stop_processes([p.proc for run in active for p in reversed(run.processes)])
            for run in active:
                for proc in run.processes:
                    proc.handle.close()
            stop_processes([router_proc], grace_s=1.5)
            router_log.close()
            restore()
        self.progress.message(f"experiment: {len(self.rows)} runs in {self._elapsed()}")
        return self.rows

    def _elapsed(self) -> str:
        return _duration(time.monotonic() - self.progress.started)


def _wait_for_port(port: int, proc: subprocess.Popen[bytes], timeout_s: float = 15.0) -> None:
    try:
        wait_for_port(port, timeout_s, proc)
    except ChildProcessError:
        raise AisleError(f"experiment: the router exited with code {proc.returncode}") from None
    except TimeoutError:
        raise AisleError(f"experiment: the router does not listen on 127.0.0.1:{port}") from None


# ---------------------------------------------------------------------------------- outputs


def _order(row: dict[str, Any]) -> tuple[int, int, int]:
    mode = row["mode"]
    return (row["humans"], row["run"], MODES.index(mode) if mode in MODES else len(MODES))


def _flat(row: dict[str, Any]) -> Iterator[tuple[str, Any]]:
    """A row's CSV cells: dicts flattened to ``<name>.<key>`` columns, lists left out."""
    for key, value in row.items():
        if isinstance(value, dict):
            for sub, count in value.items():
                yield f"{key}.{sub}", count
        elif not isinstance(value, list):
            yield key, value


def write_results(out: Path, rows: list[dict[str, Any]]) -> None:
    """Write ``runs.jsonl`` (one object per run) and ``runs.csv``, runs in order."""
    rows = sorted(rows, key=_order)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "runs.jsonl").open("w") as handle:
        for row in rows:
            handle.write(json.dumps(row, sort_keys=True) + "\n")
    flat = [dict(_flat(row)) for row in rows]
    names = {name for cells in flat for name in cells}
    columns = [c for c in LEADING_COLUMNS if c in names] + sorted(names - set(LEADING_COLUMNS))
    with (out / "runs.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(flat)


def remeasure_runs(out: Path) -> int:
    """Measure every completed run of ``OUT/runs.jsonl`` again from its record (after the
    metrics' definitions changed: the records are the truth) and rewrite the outputs.
    A record is looked for at its row's path, then under ``OUT/records/``. Returns how many
    runs were measured; raises :class:`ConfigError` for a run whose record is gone."""
    from services.common.layout import load_layout
    from services.experiment.metrics import record_metrics

    rows = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines() if line]
    info_path = out / "experiment.json"
    info = json.loads(info_path.read_text()) if info_path.is_file() else {}
    layout = load_layout(info.get("layout", "default"))
    positions = {n: (node.x, node.y) for n, node in layout.nodes.items()}
    measured = 0
    for row in rows:
        if row.get("status") != "ok":
            continue
        candidates = [Path(row.get("record", "")), out / "records" / f"{row.get('site')}.jsonl"]
        record = next((p for p in candidates if p.is_file()), None)
        if record is None:
            raise ConfigError(f"experiment-report: the record of {row.get('site')} is gone")
        row.update(record_metrics(record, positions))
        measured += 1
    write_results(out, rows)
    return measured


def _children_cpu_s() -> float:
    """CPU seconds (user + system) of the finished child processes so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_experiment(config: ExperimentConfig, stream: TextIO = sys.stderr) -> list[dict[str, Any]]:
    """Plan, run and measure the whole experiment; writes OUT/runs.jsonl, runs.csv and
    experiment.json (the configuration and timings). Returns the result rows."""
    config.validate()
    config.out.mkdir(parents=True, exist_ok=True)
    hir_flag = hir_mode_flag() if HIR_MODES & set(config.modes) else None
    if HIR_MODES & set(config.modes) and hir_flag is None:
        stream.write(
            "experiment: WARNING: `aisle hir` is not available; shir / phir runs go without "
            "the HIR service (the planner gets no HIR reports)\n"
        )
    specs = plan_runs(config)
    started, cpu_before = time.monotonic(), _children_cpu_s()
    rows = ExperimentRunner(config, specs, hir_mode_flag=hir_flag, stream=stream).run()
    wall_s, cpu_s = time.monotonic() - started, _children_cpu_s() - cpu_before
    info = {
        **{k: str(v) if isinstance(v, Path) else v for k, v in asdict(config).items()},
        "hir_service": hir_flag is not None,
        "wall_s": round(wall_s, 1),
        "runs_total": len(rows),
        "runs_failed": sum(1 for r in rows if r["status"] != "ok"),
        "wall_s_per_run": round(wall_s / max(1, len(rows)), 1),
        "cpu_s": round(cpu_s, 1),
        "cpu_cores_busy": round(cpu_s / wall_s, 2) if wall_s else 0.0,
    }
    (config.out / "experiment.json").write_text(json.dumps(info, indent=1) + "\n")
    return rows
