"""The service runtime's diagnostics: allocation snapshots for finding what grows."""

from __future__ import annotations

import threading
import tracemalloc

from services.common.runtime import _start_tracemalloc


def test_no_tracing_unless_asked(monkeypatch):
    monkeypatch.delenv("AISLE_TRACEMALLOC_DIR", raising=False)
    assert _start_tracemalloc("fleet", threading.Event()) is None


def test_snapshots_are_written_periodically_and_at_the_stop(monkeypatch, tmp_path):
    monkeypatch.setenv("AISLE_TRACEMALLOC_DIR", str(tmp_path))
    monkeypatch.setenv("AISLE_TRACEMALLOC_EVERY_S", "0.05")
    stopping = threading.Event()
    try:
        thread = _start_tracemalloc("fleet", stopping)
        assert thread is not None
        kept = [bytearray(1000) for _ in range(100)]  # something to see
        threading.Event().wait(0.2)
        stopping.set()
        thread.join(timeout=10)
        assert not thread.is_alive()
    finally:
        tracemalloc.stop()
    snapshots = sorted(tmp_path.glob("fleet-*.snap"))
    assert len(snapshots) >= 2, "one every period and one at the stop"
    last = tracemalloc.Snapshot.load(str(snapshots[-1]))
    assert sum(stat.size for stat in last.statistics("filename")) >= 100_000
    assert kept
