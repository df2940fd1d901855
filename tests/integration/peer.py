"""A tiny bus participant for integration tests, run as ``python -m tests.integration.peer``.

* ``listen``: subscribe to robot states, print each decoded message as a JSON line, and print
  the reject counters when asked (on ``plans/*`` arrival of a "report" plan) or at exit.
* ``publish``: publish N RobotStates, then garbage, then N more.
* ``alive``: declare a liveliness token and wait to be killed.
"""

from __future__ import annotations

import argparse
import sys
import time

from services.common.bus import Inbox, QoS, Received
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.runtime import service_context
from services.common.settings import ServiceSettings
from tests.integration.jsonlines import emit


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("role", choices=["listen", "publish", "alive"])
    parser.add_argument("--connect", required=True)
    parser.add_argument("--site", required=True)
    parser.add_argument("--count", type=int, default=5)
    args = parser.parse_args()
    settings = ServiceSettings(site=args.site, connect=[args.connect], instance=args.role)
    with service_context(f"peer-{args.role}", settings) as ctx:
        keys = ctx.keys
        if args.role == "listen":
            inbox: Inbox[Received] = Inbox()
            ctx.bus.subscribe_inbox(keys.robot_states(), pb.RobotStates, inbox)
            emit({"ready": True})
            while True:
                item = inbox.get(timeout=0.2)
                if item is None:
                    continue
                robots = [r.id for r in item.message.robots]
                emit({"seq": item.message.seq, "robots": robots})
                if item.message.seq == 10_000:
                    stats = ctx.bus.stats.snapshot()
                    emit({"stats": stats})
        elif args.role == "publish":
            time.sleep(0.5)  # let the subscription propagate through the router
            for seq in range(1, args.count + 1):
                msg = pb.RobotStates(seq=seq, robots=[pb.RobotState(id=f"r{seq}")])
                ctx.bus.publish(keys.robot_states(), msg, QoS.COMMAND)
            ctx.bus.put_raw(keys.robot_states(), b"\xff\x00garbage", "text/plain")
            ctx.bus.put_raw(
                keys.robot_states(), b"\xff\xff\xff", "application/protobuf;aisle.v1.RobotStates"
            )
            ctx.bus.publish(keys.robot_states(), pb.Order(id="o1"), QoS.COMMAND)
            for seq in range(args.count + 1, 2 * args.count + 1):
                msg = pb.RobotStates(seq=seq, robots=[pb.RobotState(id=f"r{seq}")])
                ctx.bus.publish(keys.robot_states(), msg, QoS.COMMAND)
            ctx.bus.publish(keys.robot_states(), pb.RobotStates(seq=10_000), QoS.COMMAND)
            time.sleep(0.5)
        else:
            emit({"ready": True})
            while True:
                time.sleep(1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
