"""Settings shared by every aisle process, read from ``AISLE_*`` environment variables.

Each service subclasses :class:`ServiceSettings` and adds its own fields (still under the
``AISLE_`` prefix, e.g. ``AISLE_CLOCK`` for the simulator). Command-line options override the
environment, which overrides the defaults; the defaults run locally against a router on
``tcp/127.0.0.1:7447``.

Any setting can also be read from a file: ``AISLE_<NAME>_FILE=/run/secrets/x`` sets
``<name>`` to the file's content (trailing whitespace stripped), below the variable itself and
the options. That is how passwords and tokens arrive as container secrets
(``AISLE_PASSWORD_FILE``, ``AISLE_API_TOKEN_FILE``) without ever being in an environment.
"""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator
from pydantic.fields import FieldInfo
from pydantic_settings import (
    BaseSettings,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from services.common.errors import ConfigError
from services.common.keys import check_chunk

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


class ServiceSettings(BaseSettings):
    """Bus and logging settings common to every service (env prefix ``AISLE_``)."""

    model_config = SettingsConfigDict(env_prefix="AISLE_", extra="ignore")

    site: str = Field("local", description="warehouse site: the key chunk after aisle/@v1/")
    mode: Literal["client", "peer", "router"] = Field("client", description="zenoh session mode")
    connect: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: [DEFAULT_ROUTER], description="zenoh endpoints to connect to"
    )
    listen: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="zenoh endpoints to listen on"
    )
    instance: str = Field(
        default_factory=lambda: socket.gethostname().split(".")[0] or "0",
        description="instance name, unique per service (liveliness and health keys)",
    )
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    log_format: Literal["text", "json"] = "text"
    user: str | None = Field(None, description="zenoh usrpwd user name")
    password: str | None = Field(None, description="zenoh usrpwd password")
    health_period_s: float = Field(2.0, gt=0, description="how often ServiceHealth is published")
    zenoh_config_file: str | None = Field(
        None,
        description="zenoh JSON5 configuration to start from; the bus settings given "
        "explicitly (options or AISLE_* variables) override it",
    )

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        """Options, then ``AISLE_<NAME>``, then ``AISLE_<NAME>_FILE``, then defaults."""
        return (
            init_settings,
            env_settings,
            FileEnvSource(settings_cls),
            dotenv_settings,
            file_secret_settings,
        )

    @field_validator("site", "instance")
    @classmethod
    def _single_chunk(cls, value: str) -> str:
        return check_chunk(value)

    @field_validator("log_level", mode="before")
    @classmethod
    def _upper(cls, value: object) -> object:
        return value.upper() if isinstance(value, str) else value

    @field_validator("connect", "listen", mode="before")
    @classmethod
    def _comma_list(cls, value: object) -> object:
        # "tcp/a:1,tcp/b:2" from a plain env var or CLI option, as well as JSON lists.
        if isinstance(value, str):
            if value.lstrip().startswith("["):
                return json.loads(value)
            return [part.strip() for part in value.split(",") if part.strip()]
        return value


class RouterSettings(ServiceSettings):
    """The zenoh router: listens, does not connect (unless bridging to another router)."""

    mode: Literal["client", "peer", "router"] = "router"
    connect: Annotated[list[str], NoDecode] = Field(default_factory=list)
    listen: Annotated[list[str], NoDecode] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    credentials_file: str | None = Field(
        None, description="usrpwd dictionary file (lines 'user:password') to require logins"
    )


class FileEnvSource(PydanticBaseSettingsSource):
    """Settings read from the files named by ``AISLE_<NAME>_FILE`` variables."""

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:
        """The content of the file ``AISLE_<FIELD_NAME>_FILE`` names, if that is set."""
        variable = f"AISLE_{field_name.upper()}_FILE"
        path = os.environ.get(variable)
        if not path:
            return None, field_name, False
        try:
            return Path(path).read_text(encoding="utf-8").rstrip(), field_name, False
        except OSError as exc:
            raise ConfigError(f"{variable}: cannot read {path}: {exc.strerror}") from None

    def __call__(self) -> dict[str, Any]:
        values: dict[str, Any] = {}
        for field_name, field in self.settings_cls.model_fields.items():
            value, key, _complex = self.get_field_value(field, field_name)
            if value is not None:
                values[key] = value
        return values
