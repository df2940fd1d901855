"""Settings shared by every aisle process, read from ``AISLE_*`` environment variables.

Each service subclasses :class:`ServiceSettings` and adds its own fields (still under the
``AISLE_`` prefix, e.g. ``AISLE_CLOCK`` for the simulator). Command-line options override the
environment, which overrides the defaults; the defaults run locally against a router on
``tcp/127.0.0.1:7447``.
"""

from __future__ import annotations

import json
import socket
from typing import Annotated, Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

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
