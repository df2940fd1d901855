"""``aisle router``: a zenoh router for local runs and tests.

A Python session opened in ``router`` mode is a real router (the same Rust core as
``zenohd``, without its REST and storage plugins). Every service connects to it as a client.
"""

from __future__ import annotations

import logging
import threading

from services.common.bus import open_session, zenoh_config
from services.common.logs import setup_logging
from services.common.runtime import install_signal_handlers
from services.common.settings import RouterSettings

log = logging.getLogger("aisle.router")


def run_router(settings: RouterSettings) -> None:
    """Run a zenoh router until SIGTERM or Ctrl-C."""
    install_signal_handlers()
    setup_logging(settings.log_level, settings.log_format)
    session = open_session(zenoh_config(settings, settings.credentials_file), describe="router")
    try:
        log.info(
            "router listening",
            extra={"listen": ",".join(settings.listen), "auth": bool(settings.credentials_file)},
        )
        forever = threading.Event()
        while not forever.wait(1.0):
            pass
    finally:
        session.close()
        log.info("router stopped")
