"""The zenoh bus as aisle uses it: sessions, typed publish/subscribe, queries, liveliness.

Rules this module enforces so services cannot get them wrong:

* Sessions: multicast scouting off; clients wait for the router forever
  (``connect/timeout_ms: -1``) so start-up order does not matter; optional usrpwd login
  (the password may come from a file: ``AISLE_PASSWORD_FILE``, see settings).
  :func:`open_session` waits in a helper thread so SIGTERM/Ctrl-C still stop a process that
  is waiting for a router that never comes.
* Every payload is a protobuf message tagged with its type (:mod:`services.common.codec`).
* QoS by profile (:class:`QoS`): plans, commands, orders and acknowledgements are reliable and
  block under congestion; pose streams drop (the next cycle supersedes them).
* Callbacks run on zenoh's threads: the wrapper copies and decodes the payload, counts and
  drops anything malformed or unexpected (never raising into zenoh), and hands the decoded
  message to the service's handler, which must not block (typically :meth:`Inbox.put`).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Generic, TypeVar

import zenoh
from google.protobuf.message import Message

from services.common import codec
from services.common.errors import AisleError, CodecError
from services.common.keys import Keys
from services.common.settings import ServiceSettings

log = logging.getLogger("aisle.bus")

T = TypeVar("T")
M = TypeVar("M", bound=Message)
Accept = type[Message] | Iterable[type[Message]] | None
_NO_ROUTE = object()


class RequestFailed(AisleError):
    """A request over the bus got no valid answer (timeout, error reply, bad reply)."""


@dataclass(frozen=True, slots=True)
class BusInputs:
    """Everything a service takes from the bus: the single source its own wiring and the bus
    fuzzer (:mod:`services.tools.fuzz_bus`) both read, so the two cannot drift apart.

    ``subscribes``: (key expression, accepted types) of every subscription; ``serves``:
    (key expression, accepted request types; ``None``: no request payload) of every
    queryable; ``lockstep``: whether it also takes the simulator's clock ticks.
    """

    service: str
    subscribes: tuple[tuple[str, Accept], ...]
    serves: tuple[tuple[str, Accept], ...] = ()
    lockstep: bool = False


class QoS(Enum):
    """Quality-of-service profiles: (congestion control, reliability, priority, express)."""

    COMMAND = (
        zenoh.CongestionControl.BLOCK,
        zenoh.Reliability.RELIABLE,
        zenoh.Priority.INTERACTIVE_HIGH,
        True,
    )
    """Plans, robot commands, instructions, orders, clock ticks and acks: never dropped."""
    EVENT = (zenoh.CongestionControl.BLOCK, zenoh.Reliability.RELIABLE, zenoh.Priority.DATA, False)
    """Events, status changes, reports: never dropped, normal priority."""
    STREAM = (
        zenoh.CongestionControl.DROP,
        zenoh.Reliability.BEST_EFFORT,
        zenoh.Priority.DATA_LOW,
        True,
    )
    """Pose streams and health beacons: the next one supersedes a lost one."""


def zenoh_config(settings: ServiceSettings, credentials_file: str | None = None) -> zenoh.Config:
    """A zenoh configuration from aisle settings (see the module docstring for the rules).

    With ``settings.zenoh_config_file`` the file is the starting point and only the bus
    settings given explicitly (options, ``AISLE_*`` variables) are written over it, so one
    file can configure ``aisle router`` and ``zenohd`` alike. ``credentials_file`` (a router's
    usrpwd dictionary, lines ``user:password``) makes every peer log in.
    """
    from_file = settings.zenoh_config_file is not None
    conf = zenoh.Config.from_file(settings.zenoh_config_file) if from_file else zenoh.Config()
    given = settings.model_fields_set

    def wanted(field: str) -> bool:
        return not from_file or field in given

    if wanted("mode"):
        conf.insert_json5("mode", json.dumps(settings.mode))
    if not from_file:
        conf.insert_json5("scouting/multicast/enabled", "false")
    if settings.connect and wanted("connect"):
        conf.insert_json5("connect/endpoints", json.dumps(settings.connect))
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
    if settings.listen and wanted("listen"):
        conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    if settings.user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(settings.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(settings.password or ""))
    if credentials_file is not None:
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(credentials_file))
    return conf


def open_session(config: zenoh.Config, *, describe: str = "router") -> zenoh.Session:
    """Open a zenoh session without making the calling thread deaf to signals.

    ``zenoh.open`` blocks in native code until the router answers; Python signal handlers
    only run once it returns. So the open runs in a daemon thread while this thread waits in
    short, interruptible steps: SIGTERM (turned into SystemExit) or Ctrl-C still end the
    process even if the router never comes.
    """
    outcome: dict[str, object] = {}
    done = threading.Event()

    def opener() -> None:
        try:
            outcome["session"] = zenoh.open(config)
        except BaseException as exc:  # handed to the waiting thread below
            outcome["error"] = exc
        finally:
            done.set()

    threading.Thread(target=opener, name="zenoh-open", daemon=True).start()
    started = time.monotonic()
    warned = False
    while not done.wait(0.1):
        if not warned and time.monotonic() - started > 2.0:
            log.info("waiting for the zenoh %s", describe)
            warned = True
    if "error" in outcome:
        raise outcome["error"]  # type: ignore[misc]
    return outcome["session"]  # type: ignore[return-value]


class BusStats:
    """Thread-safe counters of what a process sent, received and rejected."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()
        self.rejects_by_reason: Counter[str] = Counter()

    def add(self, name: str, amount: int = 1) -> None:
        """Increase counter ``name``."""
        with self._lock:
            self._counts[name] += amount

    def reject(self, reason: str) -> int:
        """Count one rejected payload; returns the total number of rejects so far."""
        with self._lock:
            self._counts["rejected"] += 1
            self.rejects_by_reason[reason] += 1
            return self._counts["rejected"]

    def get(self, name: str) -> int:
        """Current value of counter ``name`` (0 if never counted)."""
        with self._lock:
            return self._counts[name]

    def snapshot(self) -> dict[str, int]:
        """A copy of every counter."""
        with self._lock:
            return dict(self._counts)


class Inbox(Generic[T]):
    """A bounded, thread-safe hand-off from zenoh callbacks to a service's main loop.

    ``put`` never blocks: when full, the oldest item is dropped and counted (a service that
    falls behind loses the stalest data first, never the newest).
    """

    def __init__(self, maxlen: int = 10_000) -> None:
        self._items: deque[T] = deque()
        self._maxlen = maxlen
        self._cond = threading.Condition()
        self.dropped = 0

    def put(self, item: T) -> None:
        """Add ``item``; drop the oldest item if the inbox is full. Safe from any thread."""
        with self._cond:
            if len(self._items) >= self._maxlen:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify()

    def get(self, timeout: float | None = None) -> T | None:
        """The oldest item, waiting up to ``timeout`` seconds; ``None`` if none arrived."""
        with self._cond:
            if not self._items and not self._cond.wait_for(lambda: bool(self._items), timeout):
                return None
            return self._items.popleft()

    def drain(self) -> list[T]:
        """Every item queued so far, oldest first, without waiting."""
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


@dataclass(frozen=True, slots=True)
class Received(Generic[M]):
    """A decoded message with the key it arrived on."""

    key: str
    message: M


class Bus:
    """Typed publish/subscribe, queries and liveliness over one zenoh session."""

    def __init__(self, session: zenoh.Session, keys: Keys, *, name: str = "aisle") -> None:
        self.session = session
        self.keys = keys
        self.name = name
        self.stats = BusStats()
        self._publishers: dict[tuple[str, str, QoS], zenoh.Publisher] = {}
        self._lock = threading.Lock()
        self._entities: list[object] = []  # keep subscribers/queryables/tokens alive

    # publishing ---------------------------------------------------------------------------
    def publish(self, key: str, message: Message, qos: QoS = QoS.COMMAND) -> None:
        """Publish ``message`` on ``key`` with the given QoS profile."""
        payload, encoding = codec.encode(message)
        publisher = self._publisher(key, encoding, qos)
        publisher.put(payload)
        self.stats.add("published")

    def _publisher(self, key: str, encoding: str, qos: QoS) -> zenoh.Publisher:
        cache_key = (key, encoding, qos)
        with self._lock:
            publisher = self._publishers.get(cache_key)
            if publisher is None:
                congestion, reliability, priority, express = qos.value
                publisher = self.session.declare_publisher(
                    key,
                    encoding=zenoh.Encoding(encoding),
                    congestion_control=congestion,
                    reliability=reliability,
                    priority=priority,
                    express=express,
                )
                self._publishers[cache_key] = publisher
            return publisher

    def put_raw(
        self, key: str, payload: bytes, encoding: str | None = None, qos: QoS = QoS.COMMAND
    ) -> None:
        """Publish raw bytes (tests and tools only: services always publish messages)."""
        congestion, _reliability, priority, express = qos.value
        self.session.put(
            key,
            payload,
            encoding=zenoh.Encoding(encoding) if encoding else None,
            congestion_control=congestion,
            priority=priority,
            express=express,
        )

    # subscribing --------------------------------------------------------------------------
    def subscribe(
        self, key: str, accept: Accept, handler: Callable[[Received[Message]], None]
    ) -> zenoh.Subscriber:
        """Call ``handler(Received)`` for each valid message of an accepted type on ``key``.

        The handler runs on a zenoh thread and must not block or call zenoh; hand off to an
        :class:`Inbox`. Malformed payloads, unexpected types and handler errors are logged
        (rate-limited), counted in :attr:`stats` and dropped.
        """
        return self.subscribe_routes([(key, accept)], handler, key=key)

    def subscribe_routes(
        self,
        routes: Sequence[tuple[str, Accept]],
        handler: Callable[[Received[Message]], None],
        *,
        key: str | None = None,
        remote_only: bool = False,
    ) -> zenoh.Subscriber:
        """One subscriber for several key expressions, each with the types it accepts.

        Each subscriber's callbacks run on their own thread, so messages on two subscribers
        may be handled in either order even when one process sent them in order. Whatever
        must keep its sending order (a lockstep participant's plans and its acknowledgement;
        the simulator's states and its tick) goes through one ``subscribe_routes`` call: one
        callback, one order. ``key`` is what is subscribed (default: the whole site); a sample
        matching no route is ignored. ``remote_only``: not this session's own publications
        (a service subscribed to its whole site would otherwise hear each of them back, and
        pay for each: the fleet manager publishes several plans and events per cycle).
        """
        compiled = [(zenoh.KeyExpr(pattern), accept) for pattern, accept in routes]

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            key_expr = sample.key_expr
            accept = next((a for pattern, a in compiled if pattern.includes(key_expr)), _NO_ROUTE)
            if accept is _NO_ROUTE:
                return
            key_str = str(key_expr)
            try:
                message = codec.decode(sample.payload.to_bytes(), str(sample.encoding), accept)
            except CodecError as exc:
                self._rejected(key_str, type(exc).__name__, exc)
                return
            except Exception as exc:  # never raise into zenoh's thread
                self._rejected(key_str, "error", exc)
                return
            self.stats.add("received")
            try:
                handler(Received(key_str, message))
            except Exception:
                self.stats.add("handler_errors")
                log.exception("message handler failed", extra={"key": key_str})

        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        subscriber = self.session.declare_subscriber(
            key or self.keys.all(), on_sample, allowed_origin=origin
        )
        self._keep(subscriber)
        return subscriber

    def subscribe_inbox(self, key: str, accept: Accept, inbox: Inbox[Received[Message]]) -> None:
        """Subscribe ``key`` and queue every accepted message into ``inbox``."""
        self.subscribe(key, accept, inbox.put)

    def _rejected(self, key: str, reason: str, exc: Exception) -> None:
        total = self.stats.reject(reason)
        if total <= 10 or total % 1000 == 0:
            log.warning(
                "dropped a bad payload",
                extra={"key": key, "reason": reason, "detail": str(exc)[:200], "total": total},
            )

    # queries ------------------------------------------------------------------------------
    def serve(self, key: str, respond: Callable[[str], Message | None]) -> zenoh.Queryable:
        """Answer queries on ``key`` with ``respond(selector_parameters)``.

        ``respond`` runs on a zenoh thread: it must only read state that is safe to read
        from another thread (e.g. a snapshot the service swaps in atomically each cycle).
        Returning ``None`` answers nothing (the querier times out or gets other replies).
        """

        def on_query(query: zenoh.Query) -> None:
            try:
                message = respond(str(query.parameters))
                if message is not None:
                    payload, encoding = codec.encode(message)
                    query.reply(query.key_expr, payload, encoding=zenoh.Encoding(encoding))
                    self.stats.add("queries_answered")
            except Exception as exc:  # never raise into zenoh's thread
                self.stats.add("query_errors")
                log.exception("query handler failed", extra={"key": key})
                query.reply_err(f"{type(exc).__name__}: {exc}".encode())
            finally:
                query.drop()  # finalise now (see :meth:`reply`)

        queryable = self.session.declare_queryable(key, on_query)
        self._keep(queryable)
        return queryable

    def query(self, key: str, accept: Accept, timeout: float = 2.0) -> list[Received[Message]]:
        """Ask every queryable on ``key``; returns the valid replies (bad ones are counted)."""
        replies: list[Received[Message]] = []
        for reply in self.session.get(key, timeout=timeout):
            if reply.ok is None:
                self.stats.reject("query_error_reply")
                log.warning("query answered with an error", extra={"key": key})
                continue
            sample = reply.ok
            try:
                message = codec.decode(sample.payload.to_bytes(), str(sample.encoding), accept)
            except CodecError as exc:
                self._rejected(str(sample.key_expr), type(exc).__name__, exc)
                continue
            replies.append(Received(str(sample.key_expr), message))
        return replies

    def request(self, key: str, message: Message, accept: Accept, timeout: float = 2.0) -> Message:
        """Send ``message`` as a request to the one queryable on ``key``; return its reply.

        Raises :class:`RequestFailed` when nobody answers within ``timeout``, when the
        answer is an error, or when it does not decode as an accepted type.
        """
        payload, encoding = codec.encode(message)
        # No consolidation: the default (latest) holds every reply back until the queryable
        # has finalised the query, so one late finalisation turned into a whole timeout.
        replies = self.session.get(
            key,
            payload=payload,
            encoding=zenoh.Encoding(encoding),
            timeout=timeout,
            congestion_control=zenoh.CongestionControl.BLOCK,
            consolidation=zenoh.ConsolidationMode.NONE,
        )
        for reply in replies:
            if reply.ok is None:
                detail = reply.err.payload.to_bytes().decode(errors="replace") if reply.err else ""
                raise RequestFailed(f"{key}: error reply: {detail}")
            sample = reply.ok
            try:
                return codec.decode(sample.payload.to_bytes(), str(sample.encoding), accept)
            except CodecError as exc:
                self._rejected(str(sample.key_expr), type(exc).__name__, exc)
                raise RequestFailed(f"{key}: bad reply: {exc}") from exc
        raise RequestFailed(f"{key}: no reply within {timeout} s")

    def serve_requests(
        self, key: str, on_request: Callable[[], None] | None = None, maxlen: int = 1024
    ) -> Inbox[zenoh.Query]:
        """A queryable whose requests the service's own loop takes with :meth:`next_request`
        (so handling them never races the loop's state) and answers with :meth:`reply`.

        ``on_request`` is called (on zenoh's thread) as each request arrives, to wake a loop
        that waits for something else: a lockstep requester waits for the reply, so every
        millisecond the request sits unseen holds the whole clock (the fleet manager polled
        every 20 ms: 10 ms per request on average).
        Beyond ``maxlen`` waiting requests the oldest is dropped (its requester times out).
        """
        inbox: Inbox[zenoh.Query] = Inbox(maxlen=maxlen)

        def on_query(query: zenoh.Query) -> None:
            inbox.put(query)
            if on_request is not None:
                on_request()

        queryable = self.session.declare_queryable(key, on_query)
        self._keep(queryable)
        return inbox

    def next_request(
        self, requests: Inbox[zenoh.Query], accept: Accept
    ) -> tuple[zenoh.Query, Message] | None:
        """The next pending request, decoded, or None. A malformed one is answered with an
        error (and counted) and skipped."""
        while True:
            query = requests.get(timeout=0)
            if query is None:
                return None
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                encoding = str(query.encoding) if query.encoding is not None else ""
                return query, codec.decode(payload, encoding, accept)
            except CodecError as exc:
                self._rejected(str(query.key_expr), type(exc).__name__, exc)
                query.reply_err(f"bad request: {exc}".encode())
                query.drop()

    @staticmethod
    def reply(query: zenoh.Query, message: Message) -> None:
        """Answer a request taken with :meth:`next_request`, and finalise it.

        The query is finalised (``drop``) at once rather than whenever Python frees the
        object: until then the requester's zenoh keeps the query open.
        """
        payload, encoding = codec.encode(message)
        try:
            query.reply(query.key_expr, payload, encoding=zenoh.Encoding(encoding))
        finally:
            query.drop()

    # liveliness ---------------------------------------------------------------------------
    def declare_alive(self, key: str) -> zenoh.LivelinessToken:
        """Declare a liveliness token on ``key``; it vanishes when this process dies."""
        token = self.session.liveliness().declare_token(key)
        self._keep(token)
        return token

    def watch_alive(self, key: str, on_change: Callable[[str, bool], None]) -> zenoh.Subscriber:
        """Call ``on_change(key, alive)`` for every token matching ``key``, current ones first."""

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                log.exception("liveliness handler failed", extra={"key": key})

        subscriber = self.session.liveliness().declare_subscriber(key, on_sample, history=True)
        self._keep(subscriber)
        return subscriber

    def alive_now(self, key: str, timeout: float = 1.0) -> list[str]:
        """The keys of the liveliness tokens matching ``key`` right now."""
        return [
            str(r.ok.key_expr) for r in self.session.liveliness().get(key, timeout=timeout) if r.ok
        ]

    def _keep(self, entity: object) -> None:
        with self._lock:
            self._entities.append(entity)
