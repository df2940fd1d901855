"""The gateway's database: SQLite in WAL mode with a small versioned schema.

Plain :mod:`sqlite3`, no ORM: the schema is a handful of tables and every query is written
out in :mod:`services.gateway.store`. One connection is shared by the HTTP handlers and the
bus bridge, serialised by a lock (SQLite has one writer at a time anyway); every write is one
transaction, committed with ``synchronous=FULL`` so that a ``202`` is only returned once the
row is on disk (WAL + FULL: a committed transaction survives a crash or a power cut).

Migrations: :data:`MIGRATIONS` is an append-only list of SQL scripts; ``PRAGMA
user_version`` holds how many have been applied. :meth:`Database.migrate` applies the missing
ones in order, each in its own transaction, when the gateway starts. A database written by a
newer gateway (a higher ``user_version``) is refused rather than misread.

URLs: ``sqlite:///relative/path.db`` (relative to the working directory),
``sqlite:////absolute/path.db``, ``sqlite:///:memory:`` (tests only), or a plain file path.
PostgreSQL is not supported yet: such a URL is refused with a :class:`ConfigError`.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from services.common.errors import AisleError, ConfigError

MIGRATIONS: tuple[str, ...] = (
    # 1: orders, their status log, human assignments.
    """
    CREATE TABLE orders (
        id TEXT PRIMARY KEY,
        rack TEXT NOT NULL DEFAULT '',
        sku TEXT NOT NULL DEFAULT '',
        quantity INTEGER NOT NULL DEFAULT 0,
        station TEXT NOT NULL DEFAULT '',
        priority INTEGER NOT NULL DEFAULT 0,
        source TEXT NOT NULL,
        idempotency_key TEXT UNIQUE,
        request_hash TEXT,
        status TEXT NOT NULL,
        robot TEXT NOT NULL DEFAULT '',
        reason TEXT NOT NULL DEFAULT '',
        cancel_requested INTEGER NOT NULL DEFAULT 0,
        created_ms INTEGER NOT NULL DEFAULT 0,
        created_at REAL NOT NULL,
        updated_at REAL NOT NULL
    );
    CREATE INDEX orders_by_status ON orders (status);
    CREATE INDEX orders_by_created ON orders (created_at, id);
    CREATE TABLE order_log (
        n INTEGER PRIMARY KEY AUTOINCREMENT,
        order_id TEXT NOT NULL REFERENCES orders (id),
        status TEXT NOT NULL,
        robot TEXT NOT NULL DEFAULT '',
        reason TEXT NOT NULL DEFAULT '',
        source TEXT NOT NULL,
        seq INTEGER NOT NULL DEFAULT 0,
        sim_ms INTEGER NOT NULL DEFAULT 0,
        at REAL NOT NULL,
        dedup TEXT UNIQUE
    );
    CREATE INDEX order_log_by_order ON order_log (order_id, n);
    CREATE TABLE assignments (
        id TEXT PRIMARY KEY,
        human TEXT NOT NULL,
        kind TEXT NOT NULL,
        target TEXT NOT NULL,
        dwell_s REAL NOT NULL,
        source TEXT NOT NULL,
        idempotency_key TEXT UNIQUE,
        request_hash TEXT,
        status TEXT NOT NULL,
        node TEXT NOT NULL DEFAULT '',
        created_at REAL NOT NULL,
        updated_at REAL NOT NULL
    );
    CREATE INDEX assignments_by_human ON assignments (human, created_at);
    """,
)
"""Schema migrations, in order; entry ``i`` brings the schema from version ``i`` to ``i+1``."""

SCHEMA_VERSION = len(MIGRATIONS)
"""The schema version this gateway writes."""


class DatabaseError(AisleError):
    """The database cannot be opened, migrated or used."""


def sqlite_path(url: str) -> str:
    """The SQLite file (or ``:memory:``) a database URL names; ConfigError for other URLs."""
    if "://" not in url:
        if not url.strip():
            raise ConfigError("database URL is empty")
        return url
    scheme, rest = url.split("://", 1)
    if scheme not in {"sqlite", "sqlite3"}:
        raise ConfigError(
            f"database URL scheme {scheme!r} is not supported: use sqlite:///path.db "
            "(PostgreSQL support is not built yet)"
        )
    if not rest.startswith("/") or rest == "/":
        raise ConfigError(f"database URL {url!r}: use sqlite:///relative.db or sqlite:////abs.db")
    path = rest[1:]  # sqlite:///x.db -> x.db ; sqlite:////abs/x.db -> /abs/x.db
    return path.split("?", 1)[0]


class Database:
    """One SQLite connection shared by threads, behind a lock (see the module docstring)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.path = sqlite_path(url)
        if self.path != ":memory:":
            Path(self.path).expanduser().parent.mkdir(parents=True, exist_ok=True)
        try:
            self._conn = sqlite3.connect(
                self.path, check_same_thread=False, isolation_level=None, timeout=10.0
            )
        except sqlite3.Error as exc:
            raise DatabaseError(f"cannot open database {self.path!r}: {exc}") from exc
        self._conn.row_factory = sqlite3.Row
        self._lock = threading.RLock()
        with self._lock:
            mode = self._conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            self.journal_mode = str(mode).lower()
            self._conn.execute("PRAGMA synchronous=FULL")
            self._conn.execute("PRAGMA foreign_keys=ON")
            self._conn.execute("PRAGMA busy_timeout=10000")

    @property
    def version(self) -> int:
        """The schema version of the database file (``PRAGMA user_version``)."""
        with self._lock:
            return int(self._conn.execute("PRAGMA user_version").fetchone()[0])

    def migrate(self) -> int:
        """Apply the missing migrations; returns how many were applied."""
        with self._lock:
            current = self.version
            if current > SCHEMA_VERSION:
                raise DatabaseError(
                    f"database {self.path!r} has schema version {current}, newer than this "
                    f"gateway's {SCHEMA_VERSION}: upgrade the gateway"
                )
            for version in range(current, SCHEMA_VERSION):
                self._conn.execute("BEGIN IMMEDIATE")
                try:
                    for statement in _statements(MIGRATIONS[version]):
                        self._conn.execute(statement)
                    self._conn.execute(f"PRAGMA user_version={version + 1}")
                    self._conn.execute("COMMIT")
                except BaseException:
                    self._conn.execute("ROLLBACK")
                    raise
            return SCHEMA_VERSION - current

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """A write transaction (``BEGIN IMMEDIATE`` ... ``COMMIT``, rolled back on error)."""
        with self._lock:
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[sqlite3.Row]:
        """Run a read query; returns every row."""
        with self._lock:
            return self._conn.execute(sql, params).fetchall()

    def ping(self) -> bool:
        """Whether the database answers a trivial query."""
        try:
            with self._lock:
                self._conn.execute("SELECT count(*) FROM orders").fetchone()
            return True
        except sqlite3.Error:
            return False

    def close(self) -> None:
        """Close the connection (checkpointing the WAL)."""
        with self._lock:
            self._conn.close()


def _statements(script: str) -> list[str]:
    return [s.strip() for s in script.split(";") if s.strip()]
