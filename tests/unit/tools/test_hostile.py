"""The bus fuzzer's payloads: every declared input is a target, and no payload it draws can
make decoding fail with anything but a CodecError."""

from __future__ import annotations

from collections import Counter

import pytest

from services.cli import SERVICES
from services.common import codec
from services.common.errors import CodecError, InvalidMessage
from services.common.keys import Keys
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.fleet.service import bus_inputs as fleet_inputs
from services.tools.hostile import HUGE_PLAN_STEPS, KINDS, HostilePayloads, targets

KEYS = Keys("fz")


def test_targets_are_what_every_service_declares_plus_the_clock_of_lockstep_ones():
    found = targets(KEYS)
    assert {t.service for t in found} == set(SERVICES)
    fleet = {(t.key, t.query) for t in found if t.service == "fleet"}
    declared = fleet_inputs(KEYS)
    assert {(k, False) for k, _ in declared.subscribes} <= fleet
    assert (KEYS.clock_tick(), False) in fleet
    assert (KEYS.rpc("fleet"), True) in fleet
    sim = {t.key for t in found if t.service == "sim"}
    assert KEYS.clock_tick() not in sim, "the simulator makes the ticks"
    assert KEYS.plan() in sim and KEYS.rpc("world_state") in sim


def test_concrete_keys_have_no_wildcards_and_stay_under_the_site():
    payloads = HostilePayloads(KEYS, seed=1, robots=["r001"], humans=["h1"])
    for target in targets(KEYS):
        for _ in range(5):
            key = payloads.concrete_key(target.key)
            assert "*" not in key and key.startswith(KEYS.base + "/")
    assert payloads.concrete_key(KEYS.plan()) in (KEYS.plan("r001"), KEYS.plan("fuzz-robot"))
    command = payloads.concrete_key(KEYS.robot_command())
    assert command in (KEYS.robot_command("r001"), KEYS.robot_command("fuzz-robot"))


def test_every_payload_decodes_or_is_a_codec_error():
    payloads = HostilePayloads(KEYS, seed=3, huge=False, now_ms=50_000)
    outcome: Counter[str] = Counter()
    for target in targets(KEYS):
        for kind in KINDS:
            for _ in range(8):
                _key, payload, encoding, drawn = payloads.draw(target, kind)
                assert drawn == kind
                try:
                    codec.decode(payload, encoding or "", target.accept or None)
                    outcome["accepted"] += 1
                except CodecError as exc:
                    outcome[type(exc).__name__] += 1
    assert outcome["DecodeError"] and outcome["InvalidMessage"] and outcome["accepted"]
    assert outcome["UnexpectedMessage"] == 0, "wrong types come under an accepted type's tag"


def test_absurd_messages_are_well_formed_but_mostly_rejected_by_validation():
    payloads = HostilePayloads(KEYS, seed=5)
    rejected = 0
    for _ in range(200):
        message = payloads.absurd(pb.RobotStates)
        assert pb.RobotStates.FromString(message.SerializeToString()) is not None
        try:
            codec.decode(*codec.encode(message))
        except InvalidMessage:
            rejected += 1
    assert rejected > 100


def test_a_huge_plan_is_drawn_and_rejected_for_its_size():
    payloads = HostilePayloads(KEYS, seed=0, robots=["r001"], now_ms=10_000)
    plans = [payloads.scenario(pb.TimedPlan) for _ in range(60)]
    huge = [p for p in plans if len(p.steps) == HUGE_PLAN_STEPS]  # type: ignore[attr-defined]
    assert huge
    with pytest.raises(InvalidMessage, match="at most"):
        codec.decode(*codec.encode(huge[0]))


def test_the_same_seed_draws_the_same_payloads():
    first = HostilePayloads(KEYS, seed=9, huge=False).batch(targets(KEYS), 300)
    second = HostilePayloads(KEYS, seed=9, huge=False).batch(targets(KEYS), 300)
    assert first == second
