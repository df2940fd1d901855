"""Bounds every decoded message must respect before any service sees it (pure: no zenoh).

Protobuf parses many hostile payloads into perfectly "valid" messages: NaN poses, times
before the epoch or centuries ahead, ids that cannot be put into a key expression, plans of
a million steps. :func:`check_message` walks a decoded message once (only the fields that are
set) and raises :class:`~services.common.errors.InvalidMessage` at the first value no aisle
service could have sent:

* every ``double`` is finite; a pose stays within :data:`MAX_COORDINATE_M` of the origin, a
  speed within [0, :data:`MAX_SPEED_M_S`], a probability within [0, 1], a duration in
  seconds within [0, :data:`MAX_DURATION_S`];
* every integer field named ``*_ms`` (sim times, durations) is within
  [0, :data:`MAX_TIME_MS`] and a plan step ends no earlier
  than it starts;
* ids that services turn into key chunks (``id``, ``robot_id``, ``human_id``,
  ``order_id``, ``robot_ids``) are empty or a valid key chunk (:func:`keys.is_chunk`) of at
  most :data:`MAX_ID_CHARS` characters, and no string exceeds :data:`MAX_STRING_CHARS`;
* the ids a message is about are set (:data:`REQUIRED`: an order without an id, a plan
  without its robot);
* no repeated field holds more than :data:`MAX_REPEATED` items, and plans (robot steps,
  worker nodes and windows) no more than :data:`MAX_PLAN_STEPS`;
* nesting is at most :data:`MAX_DEPTH` levels (the schema has fewer).

What depends on state (an unknown robot, a plan starting in the past, a rack that does not
exist) is the receiving service's to judge; this module only rejects what is absurd in
itself, so it never needs the layout or the clock.
"""

from __future__ import annotations

import keyword
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import Message

from services.common.errors import InvalidMessage
from services.common.keys import is_chunk

MAX_PAYLOAD_BYTES = 16 * 1024 * 1024
"""Larger payloads are refused before they are parsed."""
MAX_COORDINATE_M = 1.0e6
"""Poses beyond a thousand kilometres from the origin are absurd for any warehouse."""
MAX_SPEED_M_S = 100.0
MAX_DURATION_S = 7 * 24 * 3600.0
MAX_TIME_MS = 10 * 365 * 24 * 3600 * 1000
"""Ten years of simulated time."""
MAX_ID_CHARS = 128
MAX_STRING_CHARS = 4096
MAX_REPEATED = 100_000
MAX_PLAN_STEPS = 20_000
"""The most steps (nodes and lanes) of one robot or worker plan: far more than a path across
the largest imported map needs."""
MAX_DEPTH = 8

REQUIRED: dict[str, tuple[str, ...]] = {
    "Order": ("id",),
    "OrderCancel": ("order_id",),
    "OrderStatus": ("order_id",),
    "TimedPlan": ("robot_id",),
    "RobotCommand": ("robot_id",),
    "RobotState": ("id",),
    "HumanState": ("id",),
    "HumanInstruction": ("human_id",),
    "HumanAssignment": ("id", "human_id"),
    "HirReport": ("human_id",),
    "TickAck": ("participant",),
}
"""Fields that must not be empty, by message name."""

_ID_FIELDS = frozenset({"id", "robot_id", "human_id", "order_id", "robot_ids"})
_PLAN_FIELDS = frozenset({("TimedPlan", "steps"), ("HumanPlan", "nodes"), ("HumanPlan", "windows")})
_INTEGERS = frozenset(
    {
        FieldDescriptor.CPPTYPE_INT32,
        FieldDescriptor.CPPTYPE_INT64,
        FieldDescriptor.CPPTYPE_UINT32,
        FieldDescriptor.CPPTYPE_UINT64,
    }
)
_FLOATS = frozenset({FieldDescriptor.CPPTYPE_DOUBLE, FieldDescriptor.CPPTYPE_FLOAT})


def check_payload_size(size: int) -> None:
    """Raise InvalidMessage when a payload of ``size`` bytes is too large to be parsed."""
    if size > MAX_PAYLOAD_BYTES:
        raise InvalidMessage(f"payload of {size} bytes exceeds {MAX_PAYLOAD_BYTES}")


def check_message(message: Message) -> None:
    """Raise InvalidMessage if ``message`` holds a value outside the bounds above."""
    if _compiled(message.DESCRIPTOR)(message, 0):
        return
    try:
        _check(message, 0)
    except _Bad as bad:
        where = ".".join([message.DESCRIPTOR.name, *reversed(bad.path)])
        raise InvalidMessage(f"{where}: {bad.reason}") from None


class _Bad(Exception):
    """A value out of bounds; ``path`` (innermost first) is filled in on the way out, so
    that valid messages (nearly all of them) never pay for building it."""

    def __init__(self, reason: str, *path: str) -> None:
        super().__init__(reason)
        self.reason, self.path = reason, list(path)


@dataclass(frozen=True, slots=True)
class _Rule:
    """What to check of one field (computed once per field of the schema)."""

    name: str
    kind: str  # "message", "map", "float", "time", "id" or "string"
    repeated: bool = False
    limit: int = MAX_REPEATED
    low: float = 0.0
    high: float = 0.0
    what: str = ""
    entry: tuple[_Rule | None, _Rule | None] | None = None  # a map's key and value rules


_PLANS: dict[str, tuple[tuple[_Rule, ...], tuple[str, ...]]] = {}
"""Per message type: the rules of its fields that need a check, and its required fields."""


def _plan(descriptor: Descriptor) -> tuple[tuple[_Rule, ...], tuple[str, ...]]:
    plan = _PLANS.get(descriptor.full_name)
    if plan is None:
        rules = tuple(r for r in map(_make_rule, descriptor.fields) if r is not None)
        plan = _PLANS[descriptor.full_name] = (rules, REQUIRED.get(descriptor.name, ()))
    return plan


def _make_rule(field: FieldDescriptor) -> _Rule | None:
    name, owner, cpp = field.name, field.containing_type.name, field.cpp_type
    repeated = field.is_repeated
    limit = MAX_PLAN_STEPS if (owner, name) in _PLAN_FIELDS else MAX_REPEATED
    if cpp == FieldDescriptor.CPPTYPE_MESSAGE:
        if field.message_type.GetOptions().map_entry:
            fields = field.message_type.fields_by_name
            entry = (_make_rule(fields["key"]), _make_rule(fields["value"]))
            return _Rule(name, "map", repeated, limit, entry=entry)
        return _Rule(name, "message", repeated, limit)
    if cpp in _FLOATS:
        low, high, what = -math.inf, math.inf, "number"
        if owner == "Pose2D" and name in ("x", "y"):
            low, high, what = -MAX_COORDINATE_M, MAX_COORDINATE_M, "metres: outside any warehouse"
        elif name == "speed":
            low, high, what = 0.0, MAX_SPEED_M_S, "speed (m/s)"
        elif name == "probability":
            low, high, what = 0.0, 1.0, "probability"
        elif name.endswith("_s"):
            low, high, what = 0.0, MAX_DURATION_S, "duration (s)"
        return _Rule(name, "float", repeated, limit, low, high, what)
    if cpp in _INTEGERS and name.endswith("_ms"):
        return _Rule(name, "time", repeated, limit, 0, MAX_TIME_MS, "time (ms)")
    if cpp == FieldDescriptor.CPPTYPE_STRING and field.type == FieldDescriptor.TYPE_STRING:
        return _Rule(name, "id" if name in _ID_FIELDS else "string", repeated, limit)
    if repeated:
        return _Rule(name, "count", repeated, limit)  # only the number of items is bounded
    return None


def _check(message: Message, depth: int) -> None:
    if depth > MAX_DEPTH:
        raise _Bad(f"nested deeper than {MAX_DEPTH} levels")
    rules, required = _plan(message.DESCRIPTOR)
    for name in required:
        if not getattr(message, name):
            raise _Bad("must not be empty", name)
    for rule in rules:
        if rule.kind == "message" and not rule.repeated:
            if message.HasField(rule.name):
                try:
                    _check(getattr(message, rule.name), depth + 1)
                except _Bad as bad:
                    bad.path.append(rule.name)
                    raise
            continue
        value = getattr(message, rule.name)
        try:
            if not rule.repeated:
                _value(rule, value, depth)
                continue
            if len(value) > rule.limit:
                raise _Bad(f"{len(value)} items, at most {rule.limit}")
            if rule.kind == "map":
                key_rule, value_rule = rule.entry  # type: ignore[misc]
                for key, item in value.items():
                    if key_rule is not None:
                        _value(key_rule, key, depth)
                    if value_rule is not None:
                        _value(value_rule, item, depth)
            elif rule.kind != "count":
                for index, item in enumerate(value):
                    try:
                        _value(rule, item, depth)
                    except _Bad as bad:
                        bad.path.append(f"[{index}]")
                        raise
        except _Bad as bad:
            if bad.path and bad.path[-1].startswith("["):
                bad.path[-1] = f"{rule.name}{bad.path[-1]}"
            else:
                bad.path.append(rule.name)
            raise
    if message.DESCRIPTOR.name == "PlanStep" and message.exit_ms < message.enter_ms:  # type: ignore[attr-defined]
        raise _Bad("exit_ms before enter_ms")


def _value(rule: _Rule, value: object, depth: int) -> None:
    kind = rule.kind
    if kind == "message":
        _check(value, depth + 1)  # type: ignore[arg-type]
    elif kind == "float":
        number = float(value)  # type: ignore[arg-type]
        if not math.isfinite(number):
            raise _Bad(f"{number} is not a finite number")
        if not rule.low <= number <= rule.high:
            raise _Bad(f"{rule.what} {number} outside [{rule.low}, {rule.high}]")
    elif kind == "time":
        if not rule.low <= value <= rule.high:  # type: ignore[operator]
            raise _Bad(f"time {value} ms outside [0, {MAX_TIME_MS}]")
    elif kind in ("string", "id"):
        text: str = value  # type: ignore[assignment]
        if len(text) > MAX_STRING_CHARS:
            raise _Bad(f"string of {len(text)} characters")
        if kind == "id" and text:
            if len(text) > MAX_ID_CHARS:
                raise _Bad(f"id of {len(text)} characters")
            if not is_chunk(text):
                raise _Bad(f"invalid id {text!r}: not a key chunk")


# The fast path ------------------------------------------------------------------------------
# Every service checks every state message of every cycle, and the generic walk above (one
# rule at a time, with its dispatch and error bookkeeping) was a large share of the
# subscribers' CPU. :func:`_fast_ok` makes the same checks, grouped per message type into
# tight loops, and only answers "certainly valid": whenever it finds anything it does not
# accept, :func:`check_message` falls back to the walk above, which alone decides and names
# the problem. So the outcome and every error message are exactly those of the walk.

_FINITE = sys.float_info.max
"""``-_FINITE <= x <= _FINITE`` holds exactly for the finite doubles (not for NaN or inf)."""
_MAX_KNOWN_IDS = 10_000
_known_ids: set[str] = set()
"""Ids already found to be valid key chunks (services send the same few ids every cycle);
bounded, so hostile traffic cannot grow it without limit."""


@dataclass(frozen=True, slots=True)
class _FastPlan:
    """One message type's checks, by kind of field (see :func:`_make_rule`)."""

    required: tuple[str, ...]
    floats: tuple[tuple[str, float, float], ...]
    times: tuple[str, ...]
    ids: tuple[str, ...]
    strings: tuple[str, ...]
    messages: tuple[str, ...]
    repeated: tuple[_Rule, ...]
    plan_step: bool


_FAST_PLANS: dict[str, _FastPlan | None] = {}
"""Per message type (full name): its fast plan, or None when it has a map field (rare
messages, checked by the walk alone)."""


def _fast_plan(descriptor: Descriptor) -> _FastPlan | None:
    name = descriptor.full_name
    if name in _FAST_PLANS:
        return _FAST_PLANS[name]
    rules, required = _plan(descriptor)
    plan: _FastPlan | None = None
    if not any(rule.kind == "map" for rule in rules):
        single = [rule for rule in rules if not rule.repeated]
        plan = _FastPlan(
            required=required,
            floats=tuple(
                (r.name, max(r.low, -_FINITE), min(r.high, _FINITE))
                for r in single
                if r.kind == "float"
            ),
            times=tuple(r.name for r in single if r.kind == "time"),
            ids=tuple(r.name for r in single if r.kind == "id"),
            strings=tuple(r.name for r in single if r.kind == "string"),
            messages=tuple(r.name for r in single if r.kind == "message"),
            repeated=tuple(rule for rule in rules if rule.repeated),
            plan_step=descriptor.name == "PlanStep",
        )
    _FAST_PLANS[name] = plan
    return plan


def _fast_id(text: str) -> bool:
    if not text or text in _known_ids:
        return True
    if len(text) > MAX_ID_CHARS or not is_chunk(text):
        return False
    if len(_known_ids) < _MAX_KNOWN_IDS:
        _known_ids.add(text)
    return True


def _fast_ok(message: Message, depth: int) -> bool:
    """Whether ``message`` certainly passes :func:`_check` (False: let the walk decide)."""
    if depth > MAX_DEPTH:
        return False
    plan = _fast_plan(message.DESCRIPTOR)
    if plan is None:
        return False
    for name in plan.required:
        if not getattr(message, name):
            return False
    for name, low, high in plan.floats:
        if not low <= getattr(message, name) <= high:
            return False
    for name in plan.times:
        if not 0 <= getattr(message, name) <= MAX_TIME_MS:
            return False
    for name in plan.ids:
        if not _fast_id(getattr(message, name)):
            return False
    for name in plan.strings:
        if len(getattr(message, name)) > MAX_STRING_CHARS:
            return False
    for name in plan.messages:
        if message.HasField(name) and not _fast_ok(getattr(message, name), depth + 1):
            return False
    for rule in plan.repeated:
        if not _fast_items(rule, getattr(message, rule.name), depth):
            return False
    return not (plan.plan_step and message.exit_ms < message.enter_ms)  # type: ignore[attr-defined]


def _fast_items(rule: _Rule, items: Sequence[object], depth: int) -> bool:
    """Whether a repeated field certainly passes the walk's checks of its items."""
    if len(items) > rule.limit:
        return False
    kind = rule.kind
    if kind == "message":
        return all(_fast_ok(item, depth + 1) for item in items)  # type: ignore[arg-type]
    if kind == "float":
        low, high = max(rule.low, -_FINITE), min(rule.high, _FINITE)
        return all(low <= item <= high for item in items)  # type: ignore[operator]
    if kind == "time":
        return all(0 <= item <= MAX_TIME_MS for item in items)  # type: ignore[operator]
    if kind == "id":
        return all(_fast_id(item) for item in items)  # type: ignore[arg-type]
    if kind == "string":
        return all(len(item) <= MAX_STRING_CHARS for item in items)  # type: ignore[arg-type]
    return kind == "count"


# The compiled fast path ---------------------------------------------------------------------
# :func:`_fast_ok` still interprets its plan: per field a loop step, a name looked up, a
# tuple unpacked. For the 800 states of a large fleet's RobotStates that was 3.6 ms a message,
# in each of the five services that read them ten times a second. :func:`_compiled` turns
# each message type's plan into the source of one function with every check written out
# (``message.speed`` rather than ``getattr(message, name)`` in a loop), nested types calling
# their own compiled functions directly; it answers exactly what :func:`_fast_ok` answers
# (tested against it), so :func:`check_message` still falls back to the walk for the rest.

_Check = Callable[[Message, int], bool]
_COMPILED: dict[str, _Check] = {}
"""Per message type (full name): its compiled fast check."""


def _compiled(descriptor: Descriptor) -> _Check:
    found = _COMPILED.get(descriptor.full_name)
    if found is None:
        found = _compile(descriptor, set())
    return found


def _attribute(name: str) -> str:
    """How generated code reads field ``name`` of ``message``."""
    if name.isidentifier() and not keyword.iskeyword(name):
        return f"message.{name}"
    return f"getattr(message, {name!r})"


def _compile(descriptor: Descriptor, compiling: set[str]) -> _Check:
    """The compiled fast check of ``descriptor`` (and of the message types it holds)."""
    name = descriptor.full_name
    plan = _fast_plan(descriptor)
    if plan is None:
        check: _Check = _never_certain
        _COMPILED[name] = check
        return check
    compiling.add(name)
    namespace: dict[str, object] = {
        "MAX_DEPTH": MAX_DEPTH,
        "MAX_TIME_MS": MAX_TIME_MS,
        "MAX_STRING_CHARS": MAX_STRING_CHARS,
        "known": _known_ids,
        "fast_id": _fast_id,
        "fast_items": _fast_items,
        "fast_ok": _fast_ok,
    }
    fields = descriptor.fields_by_name
    lines = ["def check(message, depth):", "    if depth > MAX_DEPTH:", "        return False"]
    for field in plan.required:
        lines += [f"    if not {_attribute(field)}:", "        return False"]
    for k, (field, low, high) in enumerate(plan.floats):
        namespace[f"low{k}"], namespace[f"high{k}"] = low, high
        lines += [f"    if not low{k} <= {_attribute(field)} <= high{k}:", "        return False"]
    for field in plan.times:
        lines += [f"    if not 0 <= {_attribute(field)} <= MAX_TIME_MS:", "        return False"]
    for field in plan.ids:
        lines += [
            f"    value = {_attribute(field)}",
            "    if value and value not in known and not fast_id(value):",
            "        return False",
        ]
    for field in plan.strings:
        lines += [f"    if len({_attribute(field)}) > MAX_STRING_CHARS:", "        return False"]
    for k, field in enumerate(plan.messages):
        namespace[f"nested{k}"] = _child(fields[field].message_type, compiling)
        # HasField only when the check fails: an unset field reads as its default, and a
        # failure there is no failure (the walk skips unset fields). Asked first, it made
        # checking 800 robot states 10 % slower (3.17 against 2.89 ms a message).
        lines += [
            f"    if not nested{k}({_attribute(field)}, depth + 1)"
            f" and message.HasField({field!r}):",
            "        return False",
        ]
    for k, rule in enumerate(plan.repeated):
        namespace[f"rule{k}"] = rule
        if rule.kind == "message":
            namespace[f"item{k}"] = _child(fields[rule.name].message_type, compiling)
            lines += [
                f"    items = {_attribute(rule.name)}",
                f"    if len(items) > {rule.limit}:",
                "        return False",
                "    for item in items:",
                f"        if not item{k}(item, depth + 1):",
                "            return False",
            ]
        else:
            lines += [
                f"    if not fast_items(rule{k}, {_attribute(rule.name)}, depth):",
                "        return False",
            ]
    if plan.plan_step:
        lines += ["    return not message.exit_ms < message.enter_ms"]
    else:
        lines += ["    return True"]
    exec(compile("\n".join(lines), f"<fast check of {name}>", "exec"), namespace)
    check = namespace["check"]  # type: ignore[assignment]
    _COMPILED[name] = check
    compiling.discard(name)
    return check


def _child(descriptor: Descriptor, compiling: set[str]) -> _Check:
    """A nested type's check: compiled, or (a type holding itself) the interpreted one."""
    if descriptor.full_name in compiling:
        return _fast_ok
    return _COMPILED.get(descriptor.full_name) or _compile(descriptor, compiling)


def _never_certain(message: Message, depth: int) -> bool:
    """The fast check of a type with a map field: the walk alone decides."""
    return False
