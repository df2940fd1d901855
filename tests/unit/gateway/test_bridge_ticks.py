"""The gateway takes a lockstep tick's states and events (they travel in the tick only)."""

from __future__ import annotations

from services.common.bus import Received
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.gateway.bridge import BusBridge
from services.gateway.settings import GatewaySettings


class _Ingest:
    def __init__(self) -> None:
        self.handled: list[object] = []

    def handle(self, message: object) -> None:
        self.handled.append(message)


def test_a_lockstep_ticks_contents_are_ingested_once() -> None:
    bridge = BusBridge(GatewaySettings(api_token="t" * 32, site="unit"))
    ingest = _Ingest()
    bridge._ingest = ingest  # type: ignore[assignment]
    tick = pb.ClockTick(tick=7, sim_ms=1400, period_ms=200, lockstep=True)
    tick.robot_states.sim_ms = 1400
    tick.human_states.add(sim_ms=1300)
    tick.human_states.add(sim_ms=1400)
    tick.events.add(sim_ms=1350).rack_delivered.robot_id = "r1"
    received = Received(bridge.keys.clock_tick(), tick)
    bridge._apply(received)
    kinds = [type(m).__name__ for m in ingest.handled]
    assert kinds == ["RobotStates", "HumanStates", "HumanStates", "Event"]
    bridge._apply(received)  # re-sent by a simulator waiting for its participants
    assert len(ingest.handled) == 4, "a re-sent tick was ingested twice"
    bridge._apply(Received(bridge.keys.clock_tick(), pb.ClockTick(tick=8, sim_ms=1600)))
    assert len(ingest.handled) == 4, "a real-time tick carries nothing"
