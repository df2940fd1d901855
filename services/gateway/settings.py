"""Settings of the gateway: one pydantic-settings object, env prefix ``AISLE_``.

Besides the bus and logging settings every service has (:class:`ServiceSettings`):

========================  =============================================  ========================
variable                  meaning                                        default
========================  =============================================  ========================
``AISLE_HOST``            HTTP address to bind                           ``127.0.0.1``
``AISLE_PORT``            HTTP port                                      ``8000``
``AISLE_API_TOKEN``       bearer token of the mutating endpoints         generated and printed
``AISLE_DATABASE_URL``    ``sqlite:///rel.db``, ``postgresql://u@h/db``  ``sqlite:///.aisle/{site}/gateway.db``
``AISLE_LAYOUT``          the warehouse layout (the simulator's)         ``default``
``AISLE_EVENTS_KEPT``     recent bus events kept in memory               ``2000``
========================  =============================================  ========================

``{site}`` in the database URL is replaced by the site: one database per site, since orders
belong to one warehouse.
"""

from __future__ import annotations

from pydantic import Field, SecretStr

from services.common.settings import ServiceSettings

DEFAULT_DATABASE_URL = "sqlite:///.aisle/{site}/gateway.db"


class GatewaySettings(ServiceSettings):
    """Settings of the gateway (env prefix ``AISLE_``)."""

    host: str = Field("127.0.0.1", description="HTTP address to bind")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port (0: any free port)")
    api_token: SecretStr | None = Field(
        None, description="bearer token required by mutating endpoints (default: generated)"
    )
    database_url: str = Field(
        DEFAULT_DATABASE_URL,
        description="sqlite:///relative, sqlite:////abs or postgresql://user:password@host/db",
    )
    layout: str = Field("default", description="the warehouse layout (the simulator's)")
    events_kept: int = Field(2000, ge=10, le=1_000_000, description="recent events kept in memory")
    reconcile_delay_s: float = Field(
        2.0, ge=0, description="wait this long after a fleet manager appears before reconciling"
    )

    @property
    def database(self) -> str:
        """The database URL with ``{site}`` replaced by the site."""
        return self.database_url.replace("{site}", self.site)
