"""The service runtime's diagnostics: allocation snapshots for finding what grows."""

from __future__ import annotations

import threading
import tracemalloc

from services.common.runtime import _start_tracemalloc


def _stop(thread: threading.Thread | None, stopping: threading.Event) -> None:
    """Stop the snapshot thread as the service does when it stops."""
    assert thread is not None
    stopping.set()
    thread.join(timeout=10)
    assert not thread.is_alive()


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
        _stop(thread, stopping)
    finally:
        tracemalloc.stop()
    snapshots = sorted(tmp_path.glob("fleet-*.snap"))
    assert len(snapshots) >= 2, "one every period and one at the stop"
    last = tracemalloc.Snapshot.load(str(snapshots[-1]))
    assert sum(stat.size for stat in last.statistics("filename")) >= 100_000
    assert kept


def test_tracing_can_start_after_the_start_up(monkeypatch, tmp_path):
    monkeypatch.setenv("AISLE_TRACEMALLOC_DIR", str(tmp_path))
    monkeypatch.setenv("AISLE_TRACEMALLOC_EVERY_S", "0.05")
    monkeypatch.setenv("AISLE_TRACEMALLOC_AFTER_S", "0.3")
    stopping = threading.Event()
    try:
        thread = _start_tracemalloc("fleet", stopping)
        assert thread is not None
        assert not tracemalloc.is_tracing(), "not during the start-up"
        for _ in range(100):
            if tracemalloc.is_tracing():
                break
            threading.Event().wait(0.05)
        assert tracemalloc.is_tracing()
        threading.Event().wait(0.1)
        _stop(thread, stopping)
    finally:
        tracemalloc.stop()
    assert list(tmp_path.glob("fleet-*.snap"))


def test_a_service_stopped_during_the_delay_writes_nothing(monkeypatch, tmp_path):
    monkeypatch.setenv("AISLE_TRACEMALLOC_DIR", str(tmp_path))
    monkeypatch.setenv("AISLE_TRACEMALLOC_AFTER_S", "60")
    stopping = threading.Event()
    _stop(_start_tracemalloc("fleet", stopping), stopping)
    assert not tracemalloc.is_tracing()
    assert not list(tmp_path.glob("fleet-*.snap"))
