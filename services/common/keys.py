"""Every zenoh key expression aisle uses, built in one place.

All keys live under the versioned root ``aisle/@v1/<site>/``. The ``@v1`` chunk is verbatim
in zenoh: wildcards never match it, so a v2 deployment on the same router is invisible to v1
services. ``<site>`` isolates warehouses (and parallel experiment runs) sharing one router.

The tree::

    aisle/@v1/<site>/clock/tick                      ClockTick          sim -> all
    aisle/@v1/<site>/clock/ack/<participant>         TickAck            all -> sim
    aisle/@v1/<site>/clock/participants/<name>       liveliness: lockstep participants
    aisle/@v1/<site>/robots/states                   RobotStates        sim, per cycle
    aisle/@v1/<site>/robots/<robot>/command          RobotCommand       fleet/hap -> sim
    aisle/@v1/<site>/plans/<robot>                   TimedPlan          fleet -> sim
    aisle/@v1/<site>/humans/states                   HumanStates        sim, per cycle
    aisle/@v1/<site>/humans/<human>/instruction      HumanInstruction   hap -> sim
    aisle/@v1/<site>/humans/<human>/assignment       HumanAssignment    gateway -> hap
    aisle/@v1/<site>/hir/<human>                     HirReport          hir -> hap
    aisle/@v1/<site>/orders/new                      Order              gateway -> fleet
    aisle/@v1/<site>/orders/cancel                   OrderCancel        gateway -> fleet
    aisle/@v1/<site>/orders/<order>/status           OrderStatus        fleet -> all
    aisle/@v1/<site>/events/<kind>                   Event              all
    aisle/@v1/<site>/health/<service>/<instance>     ServiceHealth      all
    aisle/@v1/<site>/@rpc/<procedure>                queryables (world_state, open_orders ...)
    aisle/@v1/<site>/alive/<service>/<instance>      liveliness tokens
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from services.common.errors import KeyExprError

ROOT = "aisle/@v1"
"""The versioned root of every key."""

# Letters, digits, '_', '-' and '.'; never '/', '*', '$', '#', '?', '@' or whitespace.
_CHUNK = re.compile(r"[A-Za-z0-9_.\-]+")


def is_chunk(value: object) -> bool:
    """Whether ``value`` is a safe single key-expression chunk (see :func:`check_chunk`)."""
    return isinstance(value, str) and bool(_CHUNK.fullmatch(value)) and value not in {".", ".."}


def check_chunk(value: str, what: str = "key chunk") -> str:
    """Return ``value`` if it is a safe single key-expression chunk, else raise KeyExprError."""
    if not is_chunk(value):
        raise KeyExprError(
            f"invalid {what} {value!r}: use letters, digits, '_', '-' or '.' "
            "(no '/', '*', '$', '#', '?', '@' or spaces)"
        )
    return value


@dataclass(frozen=True, slots=True)
class Keys:
    """Key expressions of one site. Every method returns a string key expression."""

    site: str

    def __post_init__(self) -> None:
        check_chunk(self.site, "site")

    @property
    def base(self) -> str:
        """``aisle/@v1/<site>``: the prefix of every key of this site."""
        return f"{ROOT}/{self.site}"

    def all(self) -> str:
        """Every key of this site (for recorders and debugging)."""
        return f"{self.base}/**"

    # clock ---------------------------------------------------------------------------
    def clock_tick(self) -> str:
        """Where the simulator publishes each ClockTick."""
        return f"{self.base}/clock/tick"

    def clock_ack(self, participant: str = "*") -> str:
        """Where a lockstep participant acknowledges a tick (``*``: all participants)."""
        if participant != "*":
            check_chunk(participant, "participant")
        return f"{self.base}/clock/ack/{participant}"

    def clock_participant(self, name: str = "*") -> str:
        """Liveliness key a lockstep participant declares while it takes part."""
        if name != "*":
            check_chunk(name, "participant")
        return f"{self.base}/clock/participants/{name}"

    # robots --------------------------------------------------------------------------
    def robot_states(self) -> str:
        """All robot states of one cycle (one RobotStates message)."""
        return f"{self.base}/robots/states"

    def robot_command(self, robot: str = "*") -> str:
        """Commands (stop, interrupt, decommission) for one robot, or all with ``*``."""
        return f"{self.base}/robots/{self._id(robot, 'robot id')}/command"

    def plan(self, robot: str = "*") -> str:
        """Timed plans for one robot, or all with ``*``."""
        return f"{self.base}/plans/{self._id(robot, 'robot id')}"

    # humans --------------------------------------------------------------------------
    def human_states(self) -> str:
        """All human states of one cycle (one HumanStates message)."""
        return f"{self.base}/humans/states"

    def human_instruction(self, human: str = "*") -> str:
        """Instructions (follow, stop, resume, wait) for one worker, or all with ``*``."""
        return f"{self.base}/humans/{self._id(human, 'human id')}/instruction"

    def human_assignment(self, human: str = "*") -> str:
        """Assignments (pick, maintenance) for one worker, or all with ``*``."""
        return f"{self.base}/humans/{self._id(human, 'human id')}/assignment"

    def hir(self, human: str = "*") -> str:
        """Intention-recognition reports for one worker, or all with ``*``."""
        return f"{self.base}/hir/{self._id(human, 'human id')}"

    # orders --------------------------------------------------------------------------
    def orders_new(self) -> str:
        """New orders, from the gateway to the fleet manager."""
        return f"{self.base}/orders/new"

    def orders_cancel(self) -> str:
        """Order cancellations, from the gateway to the fleet manager."""
        return f"{self.base}/orders/cancel"

    def order_status(self, order: str = "*") -> str:
        """Status changes of one order, or all with ``*``."""
        return f"{self.base}/orders/{self._id(order, 'order id')}/status"

    # events, health, rpc, liveliness -------------------------------------------------
    def events(self, kind: str = "*") -> str:
        """Events of one kind (``rack_delivered``, ``encounter`` ...), or all with ``*``."""
        return f"{self.base}/events/{self._id(kind, 'event kind')}"

    def health(self, service: str = "*", instance: str = "*") -> str:
        """Periodic ServiceHealth of one service instance (wildcards allowed)."""
        return f"{self.base}/health/{self._id(service, 'service')}/{self._id(instance, 'instance')}"

    def rpc(self, procedure: str) -> str:
        """A queryable answering current state, e.g. ``rpc("world_state")``."""
        return f"{self.base}/@rpc/{check_chunk(procedure, 'procedure')}"

    def alive(self, service: str = "*", instance: str = "*") -> str:
        """Liveliness token of a service instance (wildcards allowed for watchers)."""
        return f"{self.base}/alive/{self._id(service, 'service')}/{self._id(instance, 'instance')}"

    # parsing -------------------------------------------------------------------------
    def chunk_after(self, key: str, prefix: str) -> str:
        """The chunk that follows ``<base>/<prefix>/`` in ``key`` (e.g. the robot id of a plan).

        Raises KeyExprError if ``key`` is not under that prefix.
        """
        head = f"{self.base}/{prefix}/"
        if not key.startswith(head):
            raise KeyExprError(f"key {key!r} is not under {head!r}")
        return key[len(head) :].split("/", 1)[0]

    @staticmethod
    def _id(value: str, what: str) -> str:
        return value if value == "*" else check_chunk(value, what)
