import pytest
from hypothesis import given
from hypothesis import strategies as st

from services.common.errors import AisleError, KeyExprError
from services.common.keys import ROOT, Keys, check_chunk


def test_every_key_is_under_the_versioned_site_root():
    keys = Keys("dc1")
    built = [
        keys.clock_tick(),
        keys.clock_ack("sim"),
        keys.clock_participant("fleet"),
        keys.robot_states(),
        keys.robot_command("r1"),
        keys.plan("r1"),
        keys.human_states(),
        keys.human_instruction("h1"),
        keys.human_assignment("h1"),
        keys.hir("h1"),
        keys.orders_new(),
        keys.orders_cancel(),
        keys.order_status("o-1"),
        keys.events("encounter"),
        keys.health("sim", "a"),
        keys.rpc("world_state"),
        keys.alive("sim", "a"),
    ]
    assert all(k.startswith(f"{ROOT}/dc1/") for k in built)
    assert len(set(built)) == len(built)


def test_known_shapes():
    keys = Keys("s")
    assert keys.plan("r7") == "aisle/@v1/s/plans/r7"
    assert keys.plan() == "aisle/@v1/s/plans/*"
    assert keys.alive() == "aisle/@v1/s/alive/*/*"
    assert keys.rpc("world_state") == "aisle/@v1/s/@rpc/world_state"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "a*b", "x$", "h#1", "q?", "@v2", " a", ".."])
def test_bad_chunks_are_rejected_with_a_reason(bad):
    with pytest.raises(KeyExprError, match="invalid"):
        check_chunk(bad)
    with pytest.raises(AisleError):
        Keys("s").plan(bad if bad != "*" else "a*")


def test_bad_site_is_rejected():
    with pytest.raises(KeyExprError, match="site"):
        Keys("a/b")


@given(st.from_regex(r"[A-Za-z0-9_\-]{1,20}", fullmatch=True))
def test_chunk_after_recovers_the_id(robot):
    keys = Keys("s")
    assert keys.chunk_after(keys.plan(robot), "plans") == robot
    assert keys.chunk_after(keys.robot_command(robot), "robots") == robot


def test_chunk_after_rejects_foreign_keys():
    with pytest.raises(KeyExprError):
        Keys("s").chunk_after("aisle/@v1/other/plans/r1", "plans")
