"""JSON lines shared by the integration test processes and the tests that read them.

The helper processes print JSON lines on stdout while their logs go to stderr, and the tests
read both through one pipe. ``print`` writes the text and the newline in two calls, so a log
record from another thread can land between them; :func:`emit` writes the whole line in one
call (one ``write`` on an unbuffered pipe, atomic below ``PIPE_BUF``), and :func:`parse`
still copes with a log record glued after the object.
"""

from __future__ import annotations

import json
import sys
from typing import Any

_DECODER = json.JSONDecoder()


def emit(item: dict[str, Any]) -> None:
    """Print ``item`` as one JSON line, in a single write."""
    sys.stdout.write(json.dumps(item) + "\n")
    sys.stdout.flush()


def parse(raw: str) -> tuple[dict[str, Any] | None, str]:
    """Split an output line into its leading JSON object (or ``None``) and the rest."""
    if not raw.startswith("{"):
        return None, raw
    try:
        item, end = _DECODER.raw_decode(raw)
    except json.JSONDecodeError:
        return None, raw
    if not isinstance(item, dict):
        return None, raw
    return item, raw[end:].strip()
