"""Run the benchmarks: ``python -m benchmarks [names...]`` (``make bench`` runs them all).

A benchmark is a module ``benchmarks/<name>.py`` defining ``main() -> dict`` at top level,
which writes ``benchmarks/results/<name>.json`` when run as ``python -m benchmarks.<name>``
(see :mod:`benchmarks.common`). Each runs in a fresh interpreter, one after the other, with
its output passed through. A benchmark fails when it exits non-zero or writes no result file;
the exit status is 1 if any failed (2 for an unknown name).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
NOT_BENCHMARKS = frozenset({"__init__", "__main__", "common"})


@dataclass(slots=True)
class Outcome:
    """How one benchmark run went."""

    name: str
    ok: bool
    seconds: float
    summary: str


def discover(folder: Path = HERE) -> list[str]:
    """Names of the modules in ``folder`` defining a top-level ``main`` function, sorted.

    The modules are parsed, not imported, so discovery is cheap and has no side effects.
    """
    names = []
    for path in sorted(folder.glob("*.py")):
        if path.stem in NOT_BENCHMARKS or path.stem.startswith("_"):
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        if any(isinstance(node, ast.FunctionDef) and node.name == "main" for node in tree.body):
            names.append(path.stem)
    return names


def run_one(name: str) -> Outcome:
    """Run ``python -m benchmarks.<name>`` in a fresh interpreter and read its result file."""
    result = RESULTS / f"{name}.json"
    before = result.stat().st_mtime_ns if result.exists() else None
    print(f"=== {name}", flush=True)
    start = time.perf_counter()
    code = subprocess.call([sys.executable, "-m", f"benchmarks.{name}"], cwd=HERE.parent)
    seconds = time.perf_counter() - start
    if code != 0:
        return Outcome(name, False, seconds, f"exit status {code}")
    if not result.exists() or result.stat().st_mtime_ns == before:
        return Outcome(name, False, seconds, f"wrote no {result.relative_to(HERE.parent)}")
    try:
        summary = str(json.loads(result.read_text()).get("summary", "ok"))
    except (OSError, json.JSONDecodeError) as exc:
        return Outcome(name, False, seconds, f"unreadable result: {exc}")
    return Outcome(name, True, seconds, summary)


def table(outcomes: list[Outcome]) -> str:
    """The final table: one row per benchmark."""
    width = max([len("benchmark"), *(len(o.name) for o in outcomes)])
    rows = [f"{'benchmark':<{width}}  status  {'time':>7}  summary"]
    rows += [
        f"{o.name:<{width}}  {'ok' if o.ok else 'FAILED':<6}  {o.seconds:6.1f}s  {o.summary}"
        for o in outcomes
    ]
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    """Run the named benchmarks (all discovered ones by default); returns the exit status."""
    names = sys.argv[1:] if argv is None else argv
    available = discover()
    unknown = [n for n in names if n not in available]
    if unknown:
        print(f"unknown benchmark(s): {', '.join(unknown)}; available: {', '.join(available)}")
        return 2
    outcomes = []
    for name in names or available:
        outcome = run_one(name)
        status = "ok" if outcome.ok else "FAILED"
        print(f"--- {name}: {status} in {outcome.seconds:.1f} s: {outcome.summary}", flush=True)
        outcomes.append(outcome)
    print()
    print(table(outcomes))
    return 0 if all(o.ok for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
