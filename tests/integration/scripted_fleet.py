"""A scripted stand-in for the fleet manager, run as ``python -m tests.integration.scripted_fleet``.

It takes part in the lockstep clock as ``fleet-script``; at tick 5 it reads the world state
(the late joiner's query), then sends robot ``r001`` a kinematically timed plan along the
shortest path to ``--goal`` starting 300 ms after that tick, prints the plan as JSON, and
keeps acknowledging ticks until the run ends. With ``--log-ticks`` it also prints, for each
tick, its number, sim time and period and how many robot and worker states came with it.
"""

from __future__ import annotations

import argparse
import sys

import networkx as nx

from services.common.bus import QoS
from services.common.clock import LockstepParticipant
from services.common.kinematics import timed_plan
from services.common.layout import load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.runtime import service_context
from services.common.settings import ServiceSettings
from tests.integration.jsonlines import emit


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", required=True)
    parser.add_argument("--site", required=True)
    parser.add_argument("--goal", required=True)
    parser.add_argument("--until-ms", type=int, required=True)
    parser.add_argument("--log-ticks", action="store_true")
    args = parser.parse_args()
    layout = load_layout("default")
    settings = ServiceSettings(site=args.site, connect=[args.connect], instance="script")
    with service_context("fleet", settings) as ctx:
        inputs = (
            [(ctx.keys.robot_states(), pb.RobotStates), (ctx.keys.human_states(), pb.HumanStates)]
            if args.log_ticks
            else []
        )
        participant = LockstepParticipant(ctx.bus, "fleet-script", inputs)
        participant.start()
        emit({"ready": True})
        while not ctx.stopping.is_set():
            step = participant.next_tick(timeout=0.5)
            if step is None:
                continue
            tick, inputs = step
            if args.log_ticks:
                kinds = [type(item.message).__name__ for item in inputs]
                line = {
                    "tick": tick.tick,
                    "sim_ms": tick.sim_ms,
                    "period_ms": tick.period_ms,
                    "robot_states": kinds.count("RobotStates"),
                    "human_states": kinds.count("HumanStates"),
                }
                emit(line)
            if tick.tick == 5:
                replies = ctx.bus.query(ctx.keys.rpc("world_state"), pb.WorldSnapshot)
                snapshot = replies[0].message
                robot = next(r for r in snapshot.robots.robots if r.id == "r001")
                path = nx.shortest_path(layout.robot_graph(), robot.node, args.goal, "length")
                plan = timed_plan(
                    layout,
                    path,
                    tick.sim_ms + 300,
                    robot_id="r001",
                    plan_id="scripted-1",
                    hold_end_ms=5000,
                )
                ctx.bus.publish(ctx.keys.plan("r001"), plan, QoS.COMMAND)
                steps = [[s.resource, s.enter_ms, s.exit_ms] for s in plan.steps]
                emit({"plan": steps})
            participant.ack(tick)
            if tick.sim_ms >= args.until_ms:
                break
    return 0


if __name__ == "__main__":
    sys.exit(main())
