"""The repository of orders, their status log and human assignments (on :mod:`.db`).

Everything the gateway accepts is written here before it is acknowledged. Status changes
from the fleet manager are written idempotently: each :class:`pb.OrderStatus` gets a dedup
key ``fleet:<order>:<seq>:<status>:<sim_ms>`` (unique in ``order_log``), so a replayed event
changes nothing twice, while the statuses of a restarted fleet manager (which counts ``seq``
from 1 again, at a later ``sim_ms``) are still recorded. A finished order stays finished: a
late non-final status is logged but does not reopen it.

Order statuses (API names): ``accepted`` (stored, not yet confirmed by the fleet manager),
``queued``, ``assigned``, ``fetching``, ``delivering``, ``at_station``, ``returning``, and
the final ``done``, ``failed``, ``cancelled``.

The open orders are also offered as a ready-made :class:`pb.OrderList`
(:attr:`Store.open_order_list`, for the bus queryable a restarted fleet manager asks). Every
change marks it stale and the next read rebuilds it: rebuilding it after every change cost a
read of every open order per accepted order, quadratic in a burst.
"""

from __future__ import annotations

import hashlib
import json
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from services.common.errors import AisleError
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.gateway.db import Connection, Database

STATUS_NAMES: dict[int, str] = {
    pb.ORDER_STATUS_CODE_QUEUED: "queued",
    pb.ORDER_STATUS_CODE_ASSIGNED: "assigned",
    pb.ORDER_STATUS_CODE_FETCHING: "fetching",
    pb.ORDER_STATUS_CODE_DELIVERING: "delivering",
    pb.ORDER_STATUS_CODE_AT_STATION: "at_station",
    pb.ORDER_STATUS_CODE_RETURNING: "returning",
    pb.ORDER_STATUS_CODE_DONE: "done",
    pb.ORDER_STATUS_CODE_FAILED: "failed",
    pb.ORDER_STATUS_CODE_CANCELLED: "cancelled",
}
"""API name of each fleet status code."""

FINAL_STATUSES = frozenset({"done", "failed", "cancelled"})
OPEN_STATUSES = frozenset(
    {"accepted", "queued", "assigned", "fetching", "delivering", "at_station", "returning"}
)
ORDER_STATUSES = (
    "accepted",
    "queued",
    "assigned",
    "fetching",
    "delivering",
    "at_station",
    "returning",
    "done",
    "failed",
    "cancelled",
)
"""Every order status, in life-cycle order."""

ASSIGNMENT_STATUSES = ("accepted", "sent", "active", "done")
"""``accepted`` stored; ``sent`` published to the planner; ``active`` the worker is on it;
``done`` the simulator reported the task finished."""


class StoreError(AisleError):
    """A request the store cannot carry out (the message says why)."""


class IdempotencyConflict(StoreError):
    """An Idempotency-Key reused with a different request body."""


class NotFound(StoreError):
    """No such order or assignment."""


class AlreadyFinished(StoreError):
    """The order is already done, failed or cancelled."""


def request_hash(body: dict[str, Any]) -> str:
    """A stable hash of a request body (to tell a retry from a different request)."""
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def storable(*values: str | None) -> bool:
    """Whether every value can be stored, and so found (PostgreSQL text holds no NUL)."""
    return not any(value is not None and "\x00" in value for value in values)


def new_id(prefix: str) -> str:
    """A fresh id that is a valid key chunk, e.g. ``ord-3f9a0c21d4e7``."""
    return f"{prefix}-{uuid.uuid4().hex[:12]}"


@dataclass(frozen=True, slots=True)
class OrderFilter:
    """Filters of :meth:`Store.list_orders` (None: no filter); times are unix seconds."""

    statuses: tuple[str, ...] = ()
    station: str | None = None
    robot: str | None = None
    since: float | None = None
    until: float | None = None


class Store:
    """Orders, their status log and human assignments, on one :class:`Database`."""

    def __init__(self, db: Database) -> None:
        self.db = db
        self._snapshot_lock = threading.Lock()
        self._open_order_list = pb.OrderList()
        self._open_stale = True

    # orders --------------------------------------------------------------------------------
    def create_order(
        self,
        *,
        rack: str,
        sku: str,
        quantity: int,
        station: str,
        priority: int,
        created_ms: int,
        idempotency_key: str | None,
        body_hash: str,
    ) -> tuple[dict[str, Any], bool]:
        """Store a new order from the API; returns it and whether it was created now.

        With an ``idempotency_key`` already used for the same body, the existing order is
        returned (``created`` False); with a different body, :class:`IdempotencyConflict`.
        """
        now = time.time()
        with self.db.transaction() as conn:
            if idempotency_key is not None:
                row = conn.execute(
                    "SELECT id, request_hash FROM orders WHERE idempotency_key = ?",
                    (idempotency_key,),
                ).fetchone()
                if row is not None:
                    if row["request_hash"] != body_hash:
                        raise IdempotencyConflict(
                            "Idempotency-Key was already used for a different order"
                        )
                    existing = self._order(conn, row["id"])
                    assert existing is not None
                    return existing, False
            order_id = new_id("ord")
            conn.execute(
                "INSERT INTO orders (id, rack, sku, quantity, station, priority, source,"
                " idempotency_key, request_hash, status, created_ms, created_at, updated_at)"
                " VALUES (?, ?, ?, ?, ?, ?, 'api', ?, ?, 'accepted', ?, ?, ?)",
                (
                    order_id,
                    rack,
                    sku,
                    quantity,
                    station,
                    priority,
                    idempotency_key,
                    body_hash,
                    created_ms,
                    now,
                    now,
                ),
            )
            self._log(conn, order_id, "accepted", "", "accepted by the gateway", "gateway", now)
            created = self._order(conn, order_id)
        self._refresh_open_orders()
        assert created is not None
        return created, True

    def record_bus_order(self, order: pb.Order) -> bool:
        """Record an order seen on the bus that the gateway did not create (e.g. a scenario's).

        Returns True if it was new. Orders the gateway made itself are already there.
        """
        if not order.id:
            return False
        now = time.time()
        with self.db.transaction() as conn:
            cursor = conn.execute(
                "INSERT INTO orders (id, rack, sku, quantity, station, priority,"
                " source, status, created_ms, created_at, updated_at)"
                " VALUES (?, ?, ?, ?, ?, ?, 'bus', 'accepted', ?, ?, ?)"
                " ON CONFLICT DO NOTHING",
                (
                    order.id,
                    order.rack,
                    order.sku,
                    order.quantity,
                    order.station,
                    order.priority,
                    order.created_ms,
                    now,
                    now,
                ),
            )
            created = cursor.rowcount == 1
            if created:
                self._log(conn, order.id, "accepted", "", "seen on the bus", "bus", now)
        if created:
            self._refresh_open_orders()
        return created

    def apply_status(self, status: pb.OrderStatus) -> dict[str, Any] | None:
        """Write a status change from the fleet manager; returns the order if anything changed.

        A replayed status (same order, seq, code and sim time) returns None and changes
        nothing. An unknown order is recorded from what the status says.
        """
        name = STATUS_NAMES.get(int(status.status))
        if name is None or not status.order_id:
            return None
        now = time.time()
        dedup = f"fleet:{status.order_id}:{status.seq}:{name}:{status.sim_ms}"
        with self.db.transaction() as conn:
            row = conn.execute(
                "SELECT status, rack, station FROM orders WHERE id = ?", (status.order_id,)
            ).fetchone()
            if row is None:
                conn.execute(
                    "INSERT INTO orders (id, rack, station, source, status, created_at,"
                    " updated_at) VALUES (?, ?, ?, 'bus', 'accepted', ?, ?)",
                    (status.order_id, status.rack, status.station, now, now),
                )
                current, rack, station = "accepted", status.rack, status.station
            else:
                current, rack, station = row["status"], row["rack"], row["station"]
            cursor = conn.execute(
                "INSERT INTO order_log (order_id, status, robot, reason, source, seq,"
                " sim_ms, at, dedup) VALUES (?, ?, ?, ?, 'fleet', ?, ?, ?, ?)"
                " ON CONFLICT DO NOTHING",
                (
                    status.order_id,
                    name,
                    status.robot_id,
                    status.reason,
                    status.seq,
                    status.sim_ms,
                    now,
                    dedup,
                ),
            )
            if cursor.rowcount == 0:
                return None  # replayed: already recorded
            new_status = (
                current if (current in FINAL_STATUSES and name not in FINAL_STATUSES) else name
            )
            changed = new_status == name
            conn.execute(
                "UPDATE orders SET status = ?, robot = CASE WHEN ? != '' THEN ? ELSE robot END,"
                " reason = CASE WHEN ? THEN ? ELSE reason END, rack = ?, station = ?,"
                " updated_at = ? WHERE id = ?",
                (
                    new_status,
                    status.robot_id,
                    status.robot_id,
                    changed,
                    status.reason,
                    rack or status.rack,
                    station or status.station,
                    now,
                    status.order_id,
                ),
            )
            order = self._order(conn, status.order_id)
        self._refresh_open_orders()
        return order

    def request_cancel(self, order_id: str, reason: str) -> dict[str, Any]:
        """Record a cancellation request; returns the order.

        An order the fleet manager never confirmed (``accepted``) is cancelled at once; any
        other open order is marked ``cancel_requested`` until the fleet confirms. Raises
        :class:`NotFound` or :class:`AlreadyFinished`.
        """
        if not storable(order_id):
            raise NotFound(f"unknown order id {order_id!r}")
        now = time.time()
        with self.db.transaction() as conn:
            row = conn.execute("SELECT status FROM orders WHERE id = ?", (order_id,)).fetchone()
            if row is None:
                raise NotFound(f"unknown order id {order_id!r}")
            if row["status"] in FINAL_STATUSES:
                raise AlreadyFinished(f"order {order_id!r} is already {row['status']}")
            if row["status"] == "accepted":
                conn.execute(
                    "UPDATE orders SET status = 'cancelled', reason = ?, cancel_requested = 1,"
                    " updated_at = ? WHERE id = ?",
                    (reason, now, order_id),
                )
                self._log(conn, order_id, "cancelled", "", reason, "gateway", now)
            else:
                conn.execute(
                    "UPDATE orders SET cancel_requested = 1, updated_at = ? WHERE id = ?",
                    (now, order_id),
                )
                self._log(
                    conn, order_id, row["status"], "", f"cancel requested: {reason}", "gateway", now
                )
            order = self._order(conn, order_id)
        self._refresh_open_orders()
        assert order is not None
        return order

    def cancel_unknown_to_fleet(self, order_ids: Sequence[str]) -> list[str]:
        """Cancel orders whose cancellation was requested but which the fleet manager no
        longer has (it restarted before confirming). Returns the ids cancelled."""
        now = time.time()
        done: list[str] = []
        with self.db.transaction() as conn:
            for order_id in order_ids:
                cursor = conn.execute(
                    "UPDATE orders SET status = 'cancelled', updated_at = ? WHERE id = ?"
                    " AND cancel_requested = 1 AND status NOT IN ('done', 'failed', 'cancelled')",
                    (now, order_id),
                )
                if cursor.rowcount:
                    reason = "cancelled (the fleet manager no longer had it)"
                    self._log(conn, order_id, "cancelled", "", reason, "gateway", now)
                    done.append(order_id)
        if done:
            self._refresh_open_orders()
        return done

    def get_order(self, order_id: str) -> dict[str, Any] | None:
        """One order with its status log, or None."""
        if not storable(order_id):
            return None
        with self.db.transaction() as conn:
            return self._order(conn, order_id, with_log=True)

    def list_orders(
        self, where: OrderFilter, offset: int = 0, limit: int = 50
    ) -> tuple[list[dict[str, Any]], int]:
        """A page of orders (newest first) matching ``where``, and how many match in all."""
        if not storable(where.station, where.robot, *where.statuses):
            return [], 0
        clauses: list[str] = []
        params: list[Any] = []
        if where.statuses:
            clauses.append(f"status IN ({', '.join('?' * len(where.statuses))})")
            params += where.statuses
        for clause, value in (
            ("station = ?", where.station),
            ("robot = ?", where.robot),
            ("created_at >= ?", where.since),
            ("created_at < ?", where.until),
        ):
            if value is not None:
                clauses.append(clause)
                params.append(value)
        sql_where = f"WHERE {' AND '.join(clauses)}" if clauses else ""
        total = self.db.query(f"SELECT count(*) AS n FROM orders {sql_where}", params)[0]["n"]
        rows = self.db.query(
            f"SELECT * FROM orders {sql_where} ORDER BY created_at DESC, id DESC LIMIT ? OFFSET ?",
            [*params, limit, offset],
        )
        return [_order_dict(row) for row in rows], int(total)

    def open_orders(self) -> list[dict[str, Any]]:
        """Every open order (oldest first), cancellation requests included."""
        placeholders = ", ".join("?" * len(OPEN_STATUSES))
        rows = self.db.query(
            f"SELECT * FROM orders WHERE status IN ({placeholders}) ORDER BY created_at, id",
            sorted(OPEN_STATUSES),
        )
        return [_order_dict(row) for row in rows]

    def counts_by_status(self) -> dict[str, int]:
        """How many orders are in each status (every status present, 0 if none)."""
        counts = dict.fromkeys(ORDER_STATUSES, 0)
        for row in self.db.query("SELECT status, count(*) AS n FROM orders GROUP BY status"):
            counts[row["status"]] = int(row["n"])
        return counts

    # human assignments ---------------------------------------------------------------------
    def create_assignment(
        self,
        *,
        human: str,
        kind: str,
        target: str,
        dwell_s: float,
        idempotency_key: str | None,
        body_hash: str,
    ) -> tuple[dict[str, Any], bool]:
        """Store a new assignment from the API; returns it and whether it was created now
        (the Idempotency-Key rules of :meth:`create_order`)."""
        now = time.time()
        with self.db.transaction() as conn:
            if idempotency_key is not None:
                row = conn.execute(
                    "SELECT * FROM assignments WHERE idempotency_key = ?", (idempotency_key,)
                ).fetchone()
                if row is not None:
                    if row["request_hash"] != body_hash:
                        raise IdempotencyConflict(
                            "Idempotency-Key was already used for a different assignment"
                        )
                    return _assignment_dict(row), False
            assignment_id = new_id("asg")
            conn.execute(
                "INSERT INTO assignments (id, human, kind, target, dwell_s, source,"
                " idempotency_key, request_hash, status, created_at, updated_at)"
                " VALUES (?, ?, ?, ?, ?, 'api', ?, ?, 'accepted', ?, ?)",
                (assignment_id, human, kind, target, dwell_s, idempotency_key, body_hash, now, now),
            )
            row = conn.execute(
                "SELECT * FROM assignments WHERE id = ?", (assignment_id,)
            ).fetchone()
        return _assignment_dict(row), True

    def record_bus_assignment(self, assignment: pb.HumanAssignment) -> bool:
        """Record an assignment seen on the bus (the gateway's own, or a scenario's).

        A new one is stored as ``sent``; the gateway's own ``accepted`` ones become ``sent``.
        Returns True if anything changed.
        """
        if not assignment.id:
            return False
        now = time.time()
        kind = {pb.ASSIGNMENT_KIND_PICK: "pick", pb.ASSIGNMENT_KIND_MAINTENANCE: "maintenance"}
        with self.db.transaction() as conn:
            cursor = conn.execute(
                "INSERT INTO assignments (id, human, kind, target, dwell_s, source,"
                " status, created_at, updated_at) VALUES (?, ?, ?, ?, ?, 'bus', 'sent', ?, ?)"
                " ON CONFLICT DO NOTHING",
                (
                    assignment.id,
                    assignment.human_id,
                    kind.get(int(assignment.kind), "unspecified"),
                    assignment.target,
                    assignment.dwell_s,
                    now,
                    now,
                ),
            )
            if cursor.rowcount:
                return True
            cursor = conn.execute(
                "UPDATE assignments SET status = 'sent', updated_at = ? WHERE id = ?"
                " AND status = 'accepted'",
                (now, assignment.id),
            )
            return cursor.rowcount == 1

    def set_assignment_status(self, assignment_id: str, status: str, node: str = "") -> bool:
        """Move an assignment forward (``sent`` -> ``active`` -> ``done``; never back).

        Returns True if it changed.
        """
        order = {s: i for i, s in enumerate(ASSIGNMENT_STATUSES)}
        now = time.time()
        with self.db.transaction() as conn:
            row = conn.execute(
                "SELECT status FROM assignments WHERE id = ?", (assignment_id,)
            ).fetchone()
            if row is None or order.get(row["status"], 0) >= order[status]:
                return False
            conn.execute(
                "UPDATE assignments SET status = ?, node = CASE WHEN ? != '' THEN ? ELSE node END,"
                " updated_at = ? WHERE id = ?",
                (status, node, node, now, assignment_id),
            )
            return True

    def get_assignment(self, assignment_id: str) -> dict[str, Any] | None:
        """One assignment, or None."""
        if not storable(assignment_id):
            return None
        rows = self.db.query("SELECT * FROM assignments WHERE id = ?", (assignment_id,))
        return _assignment_dict(rows[0]) if rows else None

    def assignments(
        self, human: str | None = None, statuses: Sequence[str] = (), limit: int = 50
    ) -> list[dict[str, Any]]:
        """Assignments (newest first), of one worker and / or in some statuses."""
        if not storable(human, *statuses):
            return []
        clauses, params = [], []
        if human is not None:
            clauses.append("human = ?")
            params.append(human)
        if statuses:
            clauses.append(f"status IN ({', '.join('?' * len(statuses))})")
            params += list(statuses)
        sql_where = f"WHERE {' AND '.join(clauses)}" if clauses else ""
        rows = self.db.query(
            f"SELECT * FROM assignments {sql_where} ORDER BY created_at DESC, id DESC LIMIT ?",
            [*params, limit],
        )
        return [_assignment_dict(row) for row in rows]

    # helpers -------------------------------------------------------------------------------
    @staticmethod
    def _log(
        conn: Connection,
        order_id: str,
        status: str,
        robot: str,
        reason: str,
        source: str,
        at: float,
    ) -> None:
        conn.execute(
            "INSERT INTO order_log (order_id, status, robot, reason, source, at)"
            " VALUES (?, ?, ?, ?, ?, ?)",
            (order_id, status, robot, reason, source, at),
        )

    @staticmethod
    def _order(conn: Connection, order_id: str, with_log: bool = False) -> dict[str, Any] | None:
        row = conn.execute("SELECT * FROM orders WHERE id = ?", (order_id,)).fetchone()
        if row is None:
            return None
        order = _order_dict(row)
        if with_log:
            order["log"] = [
                {
                    "status": r["status"],
                    "robot": r["robot"],
                    "reason": r["reason"],
                    "source": r["source"],
                    "seq": r["seq"],
                    "sim_ms": r["sim_ms"],
                    "at": r["at"],
                }
                for r in conn.execute(
                    "SELECT * FROM order_log WHERE order_id = ? ORDER BY n", (order_id,)
                )
            ]
        return order

    @property
    def open_order_list(self) -> pb.OrderList:
        """Every open order without a cancellation request, oldest first, as bus messages."""
        # Read and rebuild under one lock: a change committed before the flag was cleared is
        # in the rows read; one committed after sets the flag again for the next read.
        with self._snapshot_lock:
            if self._open_stale:
                self._open_stale = False
                placeholders = ", ".join("?" * len(OPEN_STATUSES))
                rows = self.db.query(
                    f"SELECT * FROM orders WHERE status IN ({placeholders})"
                    " AND cancel_requested = 0 ORDER BY created_at, id",
                    sorted(OPEN_STATUSES),
                )
                self._open_order_list = pb.OrderList(
                    orders=[order_message(_order_dict(r)) for r in rows]
                )
            return self._open_order_list

    def _refresh_open_orders(self) -> None:
        """A committed change: the open-order list is rebuilt when next read."""
        with self._snapshot_lock:
            self._open_stale = True


def order_message(order: dict[str, Any]) -> pb.Order:
    """The bus message of a stored order."""
    return pb.Order(
        id=order["id"],
        rack=order["rack"] if not order["sku"] else "",
        sku=order["sku"],
        quantity=order["quantity"],
        station=order["station"],
        priority=order["priority"],
        created_ms=order["created_ms"],
    )


def _order_dict(row: Any) -> dict[str, Any]:
    return {
        "id": row["id"],
        "rack": row["rack"],
        "sku": row["sku"],
        "quantity": row["quantity"],
        "station": row["station"],
        "priority": row["priority"],
        "status": row["status"],
        "robot": row["robot"],
        "reason": row["reason"],
        "source": row["source"],
        "cancel_requested": bool(row["cancel_requested"]),
        "created_ms": row["created_ms"],
        "created_at": row["created_at"],
        "updated_at": row["updated_at"],
    }


def _assignment_dict(row: Any) -> dict[str, Any]:
    return {
        "id": row["id"],
        "human": row["human"],
        "kind": row["kind"],
        "target": row["target"],
        "dwell_s": row["dwell_s"],
        "status": row["status"],
        "source": row["source"],
        "node": row["node"],
        "created_at": row["created_at"],
        "updated_at": row["updated_at"],
    }
