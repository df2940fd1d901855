"""The access-control section of deploy/zenoh/router.json5 against the deployment's users
and keys (the router itself enforcing it: tests/integration/test_bus_acl.py)."""

from __future__ import annotations

import json
import re

import pytest
import zenoh

from services.common.keys import Keys
from tests.conftest import REPO

KEYS = Keys("dc1")


@pytest.fixture(scope="module")
def acl() -> dict:
    config = zenoh.Config.from_file(str(REPO / "deploy" / "zenoh" / "router.json5"))
    return json.loads(config.get_json("access_control"))


def secrets_users() -> set[str]:
    script = (REPO / "deploy" / "make-secrets.sh").read_text()
    match = re.search(r"^users=\(([^)]*)\)", script, re.MULTILINE)
    assert match, "make-secrets.sh lists its users as users=(...)"
    return set(match.group(1).split())


def may_put(acl: dict, user: str, key: str) -> bool:
    """Whether a policy of ``user`` has an allow rule for ingress puts including ``key``."""
    subjects = {s["id"] for s in acl["subjects"] if user in (s["usernames"] or [])}
    rules = {r["id"]: r for r in acl["rules"]}
    for policy in acl["policies"]:
        if not subjects & set(policy["subjects"]):
            continue
        for rule in (rules[r] for r in policy["rules"]):
            if "put" in rule["messages"] and "ingress" in rule["flows"]:
                exprs = [zenoh.KeyExpr(k) for k in rule["key_exprs"]]
                if any(e.includes(zenoh.KeyExpr(key)) for e in exprs):
                    assert rule["permission"] == "allow"
                    return True
    return False


def test_access_control_is_on_and_denies_by_default(acl):
    assert acl["enabled"] is True and acl["default_permission"] == "deny"


def test_every_deployment_user_has_exactly_one_role_and_every_reference_exists(acl):
    users = secrets_users()
    listed = [u for s in acl["subjects"] for u in (s["usernames"] or [])]
    assert sorted(listed) == sorted(users)
    rules, subjects = {r["id"] for r in acl["rules"]}, {s["id"] for s in acl["subjects"]}
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= rules and set(policy["subjects"]) <= subjects


@pytest.mark.parametrize(
    ("user", "key", "allowed"),
    [
        ("fleet", KEYS.plan("r001"), True),
        ("gateway", KEYS.plan("r001"), False),
        ("hap", KEYS.plan("r001"), False),
        ("fleet", KEYS.robot_command("r001"), True),
        ("gateway", KEYS.robot_command("r001"), True),
        ("hir", KEYS.robot_command("r001"), False),
        ("hap", KEYS.robot_command("r001"), False),
        ("gateway", KEYS.orders_new(), True),
        ("sim", KEYS.orders_new(), True),
        ("operator", KEYS.orders_new(), False),
        ("sim", KEYS.clock_tick(), True),
        ("fleet", KEYS.clock_tick(), False),
        ("fleet", KEYS.clock_ack("fleet"), True),
        ("fleet", KEYS.clock_ack("hap"), False),
        ("hap", KEYS.human_instruction("h1"), True),
        ("gateway", KEYS.human_instruction("h1"), False),
        ("hir", KEYS.hir("h1"), True),
        ("hap", KEYS.hir("h1"), False),
        ("fleet", KEYS.order_status("o1"), True),
        ("gateway", KEYS.order_status("o1"), False),
        ("hir", KEYS.health("hir", "vm"), True),
        ("hir", KEYS.health("fleet", "vm"), False),
        ("router", KEYS.health("router", "vm"), False),
    ],
)
def test_who_may_put_where(acl, user, key, allowed):
    assert may_put(acl, user, key) is allowed
