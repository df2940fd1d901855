"""Pure parts of the bus library: settings, the inbox, the stats and zenoh configuration."""

import json
import threading

import pytest

from services.common.bus import BusStats, Inbox, zenoh_config
from services.common.settings import RouterSettings, ServiceSettings


def test_settings_defaults_run_locally(monkeypatch):
    for var in ("AISLE_SITE", "AISLE_CONNECT", "AISLE_MODE"):
        monkeypatch.delenv(var, raising=False)
    settings = ServiceSettings()
    assert settings.site == "local"
    assert settings.mode == "client"
    assert settings.connect == ["tcp/127.0.0.1:7447"]


def test_settings_from_environment(monkeypatch):
    monkeypatch.setenv("AISLE_SITE", "dc2")
    monkeypatch.setenv("AISLE_CONNECT", "tcp/10.0.0.1:7447,tcp/10.0.0.2:7447")
    monkeypatch.setenv("AISLE_LOG_LEVEL", "debug")
    settings = ServiceSettings()
    assert settings.site == "dc2"
    assert settings.connect == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert settings.log_level == "DEBUG"


def test_bad_site_in_settings_is_rejected():
    with pytest.raises(ValueError, match="invalid"):
        ServiceSettings(site="a/b")


def test_client_config_waits_for_the_router_and_never_scouts():
    conf = zenoh_config(ServiceSettings(connect=["tcp/127.0.0.1:1"], user="u", password="p"))
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("connect/timeout_ms")) == -1
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "u"


def test_router_config_listens():
    conf = zenoh_config(RouterSettings(listen=["tcp/127.0.0.1:2"]))
    assert json.loads(conf.get_json("mode")) == "router"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:2"]


def test_inbox_drops_the_oldest_when_full():
    inbox: Inbox[int] = Inbox(maxlen=3)
    for i in range(5):
        inbox.put(i)
    assert inbox.dropped == 2
    assert inbox.drain() == [2, 3, 4]
    assert inbox.get(timeout=0.01) is None


def test_inbox_hands_off_between_threads():
    inbox: Inbox[int] = Inbox()
    threading.Timer(0.05, inbox.put, args=(42,)).start()
    assert inbox.get(timeout=5) == 42


def test_stats_count_rejects_by_reason():
    stats = BusStats()
    stats.reject("DecodeError")
    stats.reject("DecodeError")
    assert stats.reject("UnexpectedMessage") == 3
    assert stats.rejects_by_reason["DecodeError"] == 2
    assert stats.snapshot()["rejected"] == 3
