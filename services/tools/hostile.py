"""Hostile payloads for every key an aisle service listens on (pure: no zenoh).

:func:`targets` reads what each service declares it takes from the bus (the ``bus_inputs``
of every service module listed in :data:`services.cli.SERVICES`, the same declaration the
service wires itself from), so a new subscription is fuzzed without anyone editing a list.
:class:`HostilePayloads` draws, for one target, payloads of these kinds:

``random``      random bytes tagged with an accepted type
``foreign``     random bytes with no or a foreign encoding
``wrong_type``  a valid message of another type under an accepted type's tag
``unknown``     a tag naming a type the schema does not have
``truncated``   a valid message cut short
``absurd``      a well-formed message whose fields are drawn from hostile values: NaN and
                infinite numbers, times before 0 or centuries ahead, unknown or malformed ids,
                enum values the schema does not define, strings of every size
``scenario``    hand-made absurd messages per type: plans in the past or of 50 000 steps,
                clock ticks from the far future, orders for racks that do not exist ...

Every payload is ``(key, bytes, encoding or None, kind)``. Plausible messages for real ids
(a valid STOP for a real robot) are never drawn: those are legitimate commands, which only
access control (``deploy/zenoh/router.json5``) can refuse to the wrong sender.
"""

from __future__ import annotations

import importlib
import random
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import Message

from services.common import codec
from services.common.keys import Keys
from services.common.pb.aisle.v1 import aisle_pb2 as pb

if TYPE_CHECKING:  # the bus module imports zenoh; this one stays pure
    from services.common.bus import BusInputs

Payload = tuple[str, bytes, str | None, str]
"""(key, payload bytes, encoding or None, kind)."""

KINDS = ("random", "foreign", "wrong_type", "unknown", "truncated", "absurd", "scenario")
HUGE_PLAN_STEPS = 50_000

_DOUBLES = (float("nan"), float("inf"), float("-inf"), 1e308, -1e308, -1.0, 1e7, 5e-324)
_SIGNED = (-1, -(2**63), 2**63 - 1, 10**15, -(10**12))
_UNSIGNED = (0, 2**64 - 1, 2**63, 1)
_INT32 = (-(2**31), 2**31 - 1, -1)
_UINT32 = (0, 2**32 - 1)
_ENUMS = (999, -7, 2**31 - 1)  # never a value the schema defines: no legitimate command

_NUMBERS: dict[int, tuple] = {
    FieldDescriptor.CPPTYPE_DOUBLE: _DOUBLES,
    FieldDescriptor.CPPTYPE_FLOAT: _DOUBLES,
    FieldDescriptor.CPPTYPE_INT64: _SIGNED,
    FieldDescriptor.CPPTYPE_UINT64: _UNSIGNED,
    FieldDescriptor.CPPTYPE_INT32: _INT32,
    FieldDescriptor.CPPTYPE_UINT32: _UINT32,
    FieldDescriptor.CPPTYPE_ENUM: _ENUMS,
}
"""The hostile values of each numeric field type."""
_BAD_IDS = ("a/b", "*", "**", "$*", "x" * 300, "with space", "@v1", "..", "é/é")
_STRINGS = ("", "\x00\x01", "é" * 500, "n99999_99999", "R_nope", "x" * 5000, "a|b|c", "phir")
_EVENT_KINDS = ("rack_delivered", "plan_rejected", "replan", "human_replan", "fuzz")


@dataclass(frozen=True, slots=True)
class Target:
    """One key expression a service listens on, with the request/message types it accepts."""

    service: str
    key: str
    accept: tuple[type[Message], ...]
    query: bool = False
    """A queryable (fuzzed with ``get`` and a payload) rather than a subscription."""


def _accepted(accept: object) -> tuple[type[Message], ...]:
    if accept is None:
        return ()
    if isinstance(accept, type):
        return (accept,)
    return tuple(accept)  # type: ignore[arg-type]


def service_inputs(keys: Keys, services: Iterable[str] | None = None) -> list[BusInputs]:
    """The ``BusInputs`` of every service (``services.<name>.service.bus_inputs``; importing
    the service modules brings in zenoh, the payload drawing below never needs it)."""
    from services.cli import SERVICES

    names = list(SERVICES) if services is None else list(services)
    inputs = []
    for name in names:
        module = importlib.import_module(f"services.{name}.service")
        inputs.append(module.bus_inputs(keys))
    return inputs


def targets(keys: Keys, services: Iterable[str] | None = None) -> list[Target]:
    """Every key each service subscribes to or serves, as declared by the services."""
    found: list[Target] = []
    for inputs in service_inputs(keys, services):
        routes = list(inputs.subscribes)
        if inputs.lockstep:
            routes.append((keys.clock_tick(), pb.ClockTick))
        found += [Target(inputs.service, key, _accepted(accept)) for key, accept in routes]
        found += [
            Target(inputs.service, key, _accepted(accept), query=True)
            for key, accept in inputs.serves
        ]
    return found


@dataclass
class HostilePayloads:
    """Draws hostile payloads for targets (see the module docstring); seeded, reproducible.

    ``robots``, ``humans`` and ``racks`` are real ids (from the world state), used only
    where the message around them is absurd (NaN, a plan in the past, a bogus path).
    """

    keys: Keys
    seed: int = 0
    robots: Sequence[str] = ("r001",)
    humans: Sequence[str] = ("h1",)
    racks: Sequence[str] = ("R001",)
    now_ms: int = 0
    huge: bool = True
    """Include 50 000-step plans (about a megabyte each)."""
    rng: random.Random = field(init=False)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)

    # keys --------------------------------------------------------------------------------
    def concrete_key(self, pattern: str) -> str:
        """``pattern`` with each ``*`` / ``**`` chunk replaced by a real or unknown id that
        fits the chunk before it (a robot id after ``plans``, an event kind after ``events``)."""
        chunks = pattern.split("/")
        for index, chunk in enumerate(chunks):
            if chunk in ("*", "**"):
                chunks[index] = self._chunk_after(chunks[index - 1])
        return "/".join(chunks)

    def _chunk_after(self, previous: str) -> str:
        rng = self.rng
        if previous == "events":
            return rng.choice(_EVENT_KINDS)
        if previous in ("robots", "plans"):
            return rng.choice([*self.robots, "fuzz-robot"])
        if previous in ("humans", "hir"):
            return rng.choice([*self.humans, "fuzz-human"])
        if previous == "orders":
            return rng.choice(["o0-0001", "fuzz-order"])
        return rng.choice(["fuzz", "fleet", "hap", "hir", "0"])

    # payloads ----------------------------------------------------------------------------
    def draw(self, target: Target, kind: str | None = None) -> Payload:
        """One hostile payload for ``target`` (of ``kind``, or a random kind)."""
        rng = self.rng
        kind = kind or rng.choice(KINDS)
        key = self.concrete_key(target.key)
        accepted = target.accept or (rng.choice(list(codec.MESSAGE_TYPES.values())),)
        message_type = rng.choice(accepted)
        tag = codec.encoding_of(message_type)
        if kind == "random":
            return key, rng.randbytes(rng.randint(0, 600)), tag, kind
        if kind == "foreign":
            encoding = rng.choice([None, "text/plain", "application/json", "zenoh/bytes"])
            return key, rng.randbytes(rng.randint(0, 100)), encoding, kind
        if kind == "wrong_type":
            others = [t for t in codec.MESSAGE_TYPES.values() if t not in accepted]
            other = rng.choice(others)
            return key, self.absurd(other).SerializeToString(), tag, kind
        if kind == "unknown":
            return key, rng.randbytes(20), "application/protobuf;aisle.v1.NoSuchMessage", kind
        if kind == "truncated":
            whole = self.scenario(message_type).SerializeToString()
            cut = rng.randint(0, max(0, len(whole) - 1))
            return key, whole[:cut] + rng.randbytes(rng.randint(0, 3)), tag, kind
        message = self.absurd(message_type) if kind == "absurd" else self.scenario(message_type)
        return key, message.SerializeToString(), tag, kind

    def batch(self, all_targets: Sequence[Target], count: int) -> list[Payload]:
        """``count`` payloads: every kind for every target in turn, then random draws."""
        out: list[Payload] = []
        cycle = [(t, k) for t in all_targets for k in KINDS]
        for index in range(count):
            if index < len(cycle):
                out.append(self.draw(*cycle[index]))
            else:
                out.append(self.draw(self.rng.choice(list(all_targets))))
        return out

    # absurd messages, generically from the schema -------------------------------------------
    def absurd(self, message_type: type[Message]) -> Message:
        """A message of ``message_type`` with every field drawn from hostile values."""
        message = message_type()
        self._fill(message, message.DESCRIPTOR, 0)
        return message

    def _fill(self, message: Message, descriptor: Descriptor, depth: int) -> None:
        rng = self.rng
        for oneof in descriptor.oneofs:
            chosen = rng.choice(oneof.fields)
            self._set(message, chosen, depth)
        for fd in descriptor.fields:
            if fd.containing_oneof is not None or rng.random() < 0.3:
                continue
            self._set(message, fd, depth)

    def _set(self, message: Message, fd: FieldDescriptor, depth: int) -> None:
        rng = self.rng
        if fd.is_repeated:
            if fd.message_type is not None and fd.message_type.GetOptions().map_entry:
                getattr(message, fd.name)[rng.choice(_STRINGS)[:50]] = rng.choice(_SIGNED)
                return
            count = rng.choice([0, 1, 3])
            container = getattr(message, fd.name)
            for _ in range(count):
                if fd.cpp_type == FieldDescriptor.CPPTYPE_MESSAGE:
                    if depth < 3:
                        self._fill(container.add(), fd.message_type, depth + 1)
                else:
                    container.append(self._scalar(fd))
            return
        if fd.cpp_type == FieldDescriptor.CPPTYPE_MESSAGE:
            if depth < 3:
                self._fill(getattr(message, fd.name), fd.message_type, depth + 1)
                if not getattr(message, fd.name).ListFields():
                    getattr(message, fd.name).SetInParent()
            return
        setattr(message, fd.name, self._scalar(fd))

    def _scalar(self, fd: FieldDescriptor) -> object:
        rng = self.rng
        cpp = fd.cpp_type
        numbers = _NUMBERS.get(cpp)
        if numbers is not None:
            return rng.choice(numbers)
        if cpp == FieldDescriptor.CPPTYPE_BOOL:
            return rng.random() < 0.5
        if cpp == FieldDescriptor.CPPTYPE_STRING:
            if fd.type == FieldDescriptor.TYPE_BYTES:
                return rng.randbytes(rng.randint(0, 40))
            if fd.name in ("id", "robot_id", "human_id", "order_id", "robot_ids"):
                return rng.choice([*_BAD_IDS, "fuzz-unknown", ""])
            return rng.choice(_STRINGS)
        raise AssertionError(f"unhandled field type of {fd.full_name}")

    # hand-made absurd messages ---------------------------------------------------------------
    def scenario(self, message_type: type[Message]) -> Message:
        """A hand-made absurd message of ``message_type`` (or a generic one if none is known)."""
        rng, now = self.rng, self.now_ms
        robot, human = rng.choice(list(self.robots)), rng.choice(list(self.humans))
        name = message_type.DESCRIPTOR.name
        if name == "TimedPlan":
            plan = pb.TimedPlan(plan_id="fuzz-plan", robot_id=robot, created_ms=now)
            style = rng.choice(["past", "huge", "unknown_robot", "unknown_node", "backwards"])
            steps = HUGE_PLAN_STEPS if style == "huge" and self.huge else 3
            for i in range(steps):
                start = max(0, now - 100_000) + i * 1000 if style == "past" else now + i * 1000
                plan.steps.add(resource=f"n{i % 20}_{i % 30}", enter_ms=start, exit_ms=start + 900)
            if style == "unknown_robot":
                plan.robot_id = "fuzz-robot"
            elif style == "unknown_node":
                plan.steps[0].resource = "nowhere|else"
            elif style == "backwards":
                plan.steps[1].enter_ms, plan.steps[1].exit_ms = now + 5000, now + 4000
            return plan
        if name == "RobotCommand":
            return pb.RobotCommand(robot_id=rng.choice(["fuzz-robot", robot]), kind=999)  # type: ignore[arg-type]
        if name == "HumanInstruction":
            instruction = pb.HumanInstruction(
                human_id=rng.choice(["fuzz-human", human]),
                kind=rng.choice([pb.INSTRUCTION_KIND_FOLLOW, 999]),  # type: ignore[arg-type]
            )
            instruction.plan.nodes.extend(["nowhere", "n0_0", "nowhere-else"])
            instruction.plan.dwell_s = float("nan") if rng.random() < 0.5 else -5.0
            return instruction
        if name == "HumanAssignment":
            return pb.HumanAssignment(
                id="fuzz-assignment",
                human_id=rng.choice(["fuzz-human", human]),
                kind=999,  # type: ignore[arg-type]
                target="nowhere",
                dwell_s=rng.choice([float("inf"), -1.0, 1e12]),
            )
        if name == "HirReport":
            report = pb.HirReport(human_id=human, deviating=True, mode="phir", sim_ms=now)
            report.goals.add(goal="nowhere", probability=rng.choice([float("nan"), 7.0, 1.0]))
            report.paths.add(goal="nowhere", nodes=["nowhere", "n0_0"], probability=1.0)
            return report
        if name == "Order":
            return pb.Order(
                id=f"fuzz-order-{rng.randrange(10**6)}",
                rack=rng.choice(["R_nope", "", *self.racks]),
                sku=rng.choice(["", "sku-nope"]),
                station=rng.choice(["", "S_nope"]),
                quantity=rng.choice([0, 2**32 - 1]),
                priority=rng.choice([-(2**31), 2**31 - 1]),
                created_ms=rng.choice([0, now]),
            )
        if name == "OrderCancel":
            return pb.OrderCancel(order_id=rng.choice(["fuzz-order", "o0-0001"]), reason="fuzz")
        if name == "ClockTick":
            return pb.ClockTick(
                tick=rng.choice([2**63, 2**64 - 1, 10**9]),
                sim_ms=rng.choice([0, now, 10**11]),
                period_ms=100,
            )
        if name == "TickAck":
            return pb.TickAck(
                tick=rng.choice([2**64 - 1, 10**9, 0]), participant=rng.choice(["fleet", "fuzz"])
            )
        if name in ("RobotStates", "HumanStates"):
            states = pb.RobotStates(sim_ms=now) if name == "RobotStates" else pb.HumanStates()
            for index in range(3):
                item = states.robots.add() if name == "RobotStates" else states.humans.add()  # type: ignore[attr-defined]
                item.id = f"fuzz-{index}" if index else (robot if name == "RobotStates" else human)
                item.pose.x = float("nan") if index == 0 else 1e6 * index
            return states
        if name == "FleetRequest":
            request = pb.FleetRequest(request_id="fuzz")
            windows = request.human_windows
            windows.human_id = "fuzz-human"
            for i in range(rng.choice([1, 30_000])):
                windows.windows.add(resource=f"n{i}", enter_ms=now - 10**6, exit_ms=now)
            return request
        if name == "Event":
            event = pb.Event(sim_ms=now)
            event.rack_delivered.robot_id = "fuzz-robot"
            return event
        return self.absurd(message_type)
