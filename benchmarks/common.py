"""Helpers shared by the benchmarks: machine facts, a calibration workload, result files.

Every benchmark module ``benchmarks/<name>.py`` defines ``main() -> dict`` and, when run as
``python -m benchmarks.<name>``, writes its figures with :func:`write_result`. The result file
carries the facts of the machine it ran on and the :func:`calibrate` figure, so runs on
different machines can be compared (divide by the calibration time to normalise roughly).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import os
import platform
import re
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

REPO = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"
CALIBRATION_N = 1_000_000
"""Iterations of the calibration loop (about 0.1 s on a 2020s server core)."""


def _calibration_workload(n: int) -> int:
    """A fixed interpreter-bound loop: integer arithmetic, a dict store and a list append."""
    acc, table, items = 0, {}, []
    for i in range(n):
        acc = (acc * 31 + i) % 1_000_003
        table[i & 1023] = acc
        if acc & 7 == 0:
            items.append(acc)
    return acc + len(items) + len(table)


def calibrate(repeat: int = 5) -> dict[str, Any]:
    """Time the fixed pure-Python workload; the best of ``repeat`` runs, in seconds.

    Interpreter-bound benchmarks (the simulator, the planner) scale roughly with this figure
    across machines and Python builds: a machine with half the calibration time runs them
    about twice as fast.
    """
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        _calibration_workload(CALIBRATION_N)
        times.append(time.perf_counter() - start)
    best = min(times)
    return {
        "workload": f"_calibration_workload({CALIBRATION_N})",
        "best_s": round(best, 4),
        "median_s": round(sorted(times)[len(times) // 2], 4),
        "mloops_per_s": round(CALIBRATION_N / best / 1e6, 3),
    }


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo (or what the platform module knows)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine()
    match = re.search(r"^model name\s*:\s*(.+)$", text, re.MULTILINE)
    return match.group(1).strip() if match else platform.processor() or platform.machine()


def git_commit(repo: Path = REPO) -> str | None:
    """The commit checked out in ``repo``, read from ``.git`` files (no git process); or None."""
    git = repo / ".git"
    try:
        if git.is_file():  # a worktree: "gitdir: <path>"
            git = Path(git.read_text().split(":", 1)[1].strip())
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref:"):
            return head
        ref = head.split(":", 1)[1].strip()
        common = git / "commondir"
        roots = [git, (git / common.read_text().strip()).resolve()] if common.is_file() else [git]
        for root in roots:
            if (root / ref).is_file():
                return (root / ref).read_text().strip()
            packed = root / "packed-refs"
            if packed.is_file():
                for line in packed.read_text().splitlines():
                    if line.endswith(" " + ref):
                        return line.split(" ", 1)[0]
    except (OSError, IndexError):
        return None
    return None


def machine_facts() -> dict[str, Any]:
    """Where and when a benchmark ran."""
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "git_commit": git_commit(),
        "argv": sys.argv,
    }


def allocated_bytes(build: Callable[[], Any]) -> int:
    """Bytes still allocated, as :mod:`tracemalloc` counts them, after ``build()`` returns
    while its result is held: the memory of what it built (released afterwards)."""
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    built = build()
    size = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    del built
    return size


def write_result(name: str, data: dict[str, Any]) -> Path:
    """Write ``benchmarks/results/<name>.json``: ``data`` plus ``benchmark`` and ``machine``.

    A ``summary`` string in ``data`` (one line) is what ``python -m benchmarks`` prints for
    the benchmark.
    """
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    payload = {"benchmark": name, **data, "machine": machine_facts()}
    path.write_text(json.dumps(payload, indent=1) + "\n")
    return path


def write_result_or_out(name: str, data: dict[str, Any], out: str) -> Path:
    """Write ``data`` to ``out`` as it is when given (a run kept apart, as the tests and
    the experiments in ``docs/`` do), else as :func:`write_result`; print ``summary`` and
    where it went. Returns the path written."""
    if out:
        path = Path(out)
        path.write_text(json.dumps(data, indent=1) + "\n")
    else:
        path = write_result(name, data)
    print(data.get("summary", ""))
    print(f"wrote {path}")
    return path


OptionsT = TypeVar("OptionsT")


def parse_dataclass_options(
    cls: type[OptionsT], env_prefix: str, prog: str, doc: str | None, argv: list[str] | None
) -> OptionsT:
    """A benchmark's options (a dataclass of plain-typed fields with defaults) from the
    command line, ``--some-field``, each defaulting to ``<env_prefix><SOME_FIELD>`` when that
    variable is set, else to the dataclass's default."""
    defaults = cls()
    parser = argparse.ArgumentParser(prog=prog, description=doc)
    for field in dataclasses.fields(defaults):  # type: ignore[arg-type]
        default = getattr(defaults, field.name)
        env = os.environ.get(f"{env_prefix}{field.name.upper()}")
        value = type(default)(env) if env is not None else default
        parser.add_argument(f"--{field.name.replace('_', '-')}", type=type(default), default=value)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    return cls(**vars(args))
