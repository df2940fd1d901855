"""Workers, their assignments, robots and their decommissioning over REST."""

from __future__ import annotations

from services.common.pb.aisle.v1 import aisle_pb2 as pb
from tests.unit.gateway.conftest import AUTH, Harness


def test_assignments_are_stored_published_and_followed(harness: Harness):
    client = harness.client
    body = {"kind": "pick", "target": "R010", "dwell_s": 12.5}
    response = client.post("/v1/humans/h1/assignments", json=body, headers=AUTH)
    assert response.status_code == 202, response.text
    created = response.json()
    assert created["status"] == "accepted" and created["human"] == "h1"
    [(key, message)] = harness.bridge.of_type(pb.HumanAssignment)
    assert key == harness.gw.keys.human_assignment("h1")
    assert (message.id, message.kind, message.target, message.dwell_s) == (
        created["id"],
        pb.ASSIGNMENT_KIND_PICK,
        "R010",
        12.5,
    )
    harness.feed(message)  # our own publication, seen back on the bus
    assert client.get("/v1/humans/h1").json()["assignments"][0]["status"] == "sent"
    state = pb.HumanStates(humans=[pb.HumanState(id="h1", assignment_id=created["id"])])
    harness.feed(state)
    assert client.get("/v1/humans/h1").json()["assignments"][0]["status"] == "active"
    done = pb.Event(
        seq=1,
        human_task_done=pb.HumanTaskDone(human_id="h1", assignment_id=created["id"], node="n5_5"),
    )
    harness.feed(done)
    [assignment] = client.get("/v1/humans/h1").json()["assignments"]
    assert assignment["status"] == "done" and assignment["node"] == "n5_5"


def test_assignment_validation(harness: Harness):
    client = harness.client
    unknown = client.post(
        "/v1/humans/h9/assignments", json={"kind": "pick", "target": "R010"}, headers=AUTH
    )
    assert unknown.status_code == 404 and "h9" in unknown.json()["message"]
    assert unknown.json()["detail"][0]["loc"] == ["path", "human_id"]
    target = client.post(
        "/v1/humans/h1/assignments", json={"kind": "pick", "target": "nowhere"}, headers=AUTH
    )
    assert target.status_code == 422 and target.json()["detail"][0]["loc"] == ["body", "target"]
    kind = client.post(
        "/v1/humans/h1/assignments", json={"kind": "dance", "target": "R010"}, headers=AUTH
    )
    assert kind.status_code == 422 and kind.json()["detail"][0]["loc"] == ["body", "kind"]
    for dwell in ("Infinity", "NaN", "-1"):
        response = client.post(
            "/v1/humans/h1/assignments",
            content=f'{{"kind": "pick", "target": "R010", "dwell_s": {dwell}}}',
            headers={**AUTH, "Content-Type": "application/json"},
        )
        assert response.status_code in (400, 422), dwell
        assert response.status_code == 400 or response.json()["detail"][0]["loc"][-1] == "dwell_s"
    no_auth = client.post("/v1/humans/h1/assignments", json={"kind": "pick", "target": "R010"})
    assert no_auth.status_code == 401
    assert harness.bridge.sent == []


def test_assignment_idempotency(harness: Harness):
    headers = {**AUTH, "Idempotency-Key": "task-7"}
    body = {"kind": "maintenance", "target": "n7_4"}
    first = harness.client.post("/v1/humans/h1/assignments", json=body, headers=headers)
    again = harness.client.post("/v1/humans/h1/assignments", json=body, headers=headers)
    assert first.json()["id"] == again.json()["id"]
    assert len(harness.bridge.of_type(pb.HumanAssignment)) == 1
    other = harness.client.post(
        "/v1/humans/h1/assignments", json={**body, "dwell_s": 3}, headers=headers
    )
    assert other.status_code == 409


def test_humans_show_plan_instruction_and_predicted_goals(harness: Harness):
    harness.feed(
        pb.HumanInstruction(
            human_id="h1",
            kind=pb.INSTRUCTION_KIND_FOLLOW,
            plan=pb.HumanPlan(plan_id="hp1", nodes=["n1_1", "n1_2"]),
            reason="new task",
        ),
        pb.HirReport(
            human_id="h1",
            deviating=True,
            goals=[pb.GoalEstimate(goal="g1", probability=0.7)],
            paths=[pb.PredictedPath(goal="g1", nodes=["n1_2", "n1_3"], probability=0.7)],
            mode="phir",
        ),
    )
    [human] = harness.client.get("/v1/humans").json()
    assert human["id"] == "h1" and human["x"] == 5 and human["activity"] == "walking"
    assert human["plan"] == ["n1_1", "n1_2"] and human["instruction"]["kind"] == "follow"
    assert human["deviating"] is True
    assert human["hir"]["goals"] == [{"goal": "g1", "probability": 0.7}]
    assert harness.client.get("/v1/humans/h2").status_code == 404


def test_robots_and_decommissioning(harness: Harness):
    client = harness.client
    order_id = harness.order()
    harness.feed(
        pb.TimedPlan(
            plan_id="p1",
            robot_id="r001",
            steps=[pb.PlanStep(resource="a", exit_ms=5), pb.PlanStep(resource="a|b", exit_ms=9)],
        ),
        pb.OrderStatus(
            order_id=order_id, status=pb.ORDER_STATUS_CODE_FETCHING, robot_id="r001", seq=1
        ),
    )
    robots = client.get("/v1/robots").json()
    assert [r["id"] for r in robots] == ["r001", "r002", "r003"]
    first = client.get("/v1/robots/r001").json()
    assert first["mode"] == "idle" and first["plan"]["resources"] == ["a", "a|b"]
    assert first["order"] == order_id
    assert client.get("/v1/robots/r404").status_code == 404
    assert client.post("/v1/robots/r001/decommission").status_code == 401
    response = client.post("/v1/robots/r001/decommission", headers=AUTH)
    assert response.status_code == 202 and response.json()["command"] == "decommission"
    back = client.post("/v1/robots/r001/recommission", json={"reason": "fixed"}, headers=AUTH)
    assert back.status_code == 202
    commands = harness.bridge.of_type(pb.RobotCommand)
    assert [(k, m.robot_id, m.kind) for k, m in commands] == [
        (harness.gw.keys.robot_command("r001"), "r001", pb.ROBOT_COMMAND_KIND_DECOMMISSION),
        (harness.gw.keys.robot_command("r001"), "r001", pb.ROBOT_COMMAND_KIND_RECOMMISSION),
    ]
    assert commands[1][1].reason == "fixed"
    assert client.post("/v1/robots/r404/decommission", headers=AUTH).status_code == 404
