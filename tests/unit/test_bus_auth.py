"""Credentials and zenoh configuration files, as the container deployment passes them."""

import json

import pytest

from services.common.bus import zenoh_config
from services.common.errors import ConfigError
from services.common.settings import RouterSettings, ServiceSettings


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch):
    for var in (
        "AISLE_USER",
        "AISLE_PASSWORD",
        "AISLE_PASSWORD_FILE",
        "AISLE_LISTEN",
        "AISLE_CONNECT",
        "AISLE_MODE",
        "AISLE_ZENOH_CONFIG_FILE",
    ):
        monkeypatch.delenv(var, raising=False)


def test_a_setting_comes_from_the_file_its_FILE_variable_names(tmp_path, monkeypatch):
    secret = tmp_path / "zenoh_password"
    secret.write_text("s3cret\n")
    monkeypatch.setenv("AISLE_USER", "fleet")
    monkeypatch.setenv("AISLE_PASSWORD_FILE", str(secret))
    settings = ServiceSettings()
    assert (settings.user, settings.password) == ("fleet", "s3cret")  # newline stripped
    conf = zenoh_config(settings)
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "fleet"
    assert json.loads(conf.get_json("transport/auth/usrpwd/password")) == "s3cret"


def test_the_variable_and_the_option_win_over_the_file(tmp_path, monkeypatch):
    secret = tmp_path / "pw"
    secret.write_text("from-file")
    monkeypatch.setenv("AISLE_PASSWORD_FILE", str(secret))
    monkeypatch.setenv("AISLE_PASSWORD", "from-env")
    assert ServiceSettings().password == "from-env"
    assert ServiceSettings(password="from-option").password == "from-option"


def test_a_missing_secret_file_is_a_config_error_naming_the_variable(tmp_path, monkeypatch):
    monkeypatch.setenv("AISLE_PASSWORD_FILE", str(tmp_path / "absent"))
    with pytest.raises(ConfigError, match="AISLE_PASSWORD_FILE"):
        ServiceSettings()


def test_without_credentials_there_is_no_login():
    conf = zenoh_config(ServiceSettings())
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) is None
    assert json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file")) is None


def test_a_router_with_a_credentials_file_requires_logins(tmp_path):
    users = tmp_path / "users"
    users.write_text("fleet:s3cret\n")
    settings = RouterSettings(credentials_file=str(users))
    conf = zenoh_config(settings, settings.credentials_file)
    assert json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file")) == str(users)


ROUTER_FILE = """// a router configuration as deploy/zenoh/router.json5 writes it
{
  mode: "router",
  listen: { endpoints: ["tcp/0.0.0.0:7999"] },
  scouting: { multicast: { enabled: false } },
  transport: { auth: { usrpwd: { dictionary_file: "/run/secrets/zenoh_users" } } },
}
"""


def test_a_config_file_is_the_start_and_only_explicit_settings_override_it(tmp_path):
    path = tmp_path / "router.json5"
    path.write_text(ROUTER_FILE)
    conf = zenoh_config(RouterSettings(zenoh_config_file=str(path)))
    # RouterSettings' default listen endpoint does not replace the file's.
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7999"]
    usrpwd = json.loads(conf.get_json("transport/auth/usrpwd"))
    assert usrpwd["dictionary_file"] == "/run/secrets/zenoh_users"
    explicit = RouterSettings(zenoh_config_file=str(path), listen=["tcp/127.0.0.1:7001"])
    conf = zenoh_config(explicit)
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7001"]
    assert json.loads(conf.get_json("mode")) == "router"


def test_the_config_file_can_come_from_the_environment(tmp_path, monkeypatch):
    path = tmp_path / "router.json5"
    path.write_text(ROUTER_FILE)
    monkeypatch.setenv("AISLE_ZENOH_CONFIG_FILE", str(path))
    monkeypatch.setenv("AISLE_LISTEN", "tcp/0.0.0.0:7447")
    conf = zenoh_config(RouterSettings())
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
