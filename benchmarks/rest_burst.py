"""A burst of orders through the REST API: all stored once, and GETs stay fast meanwhile.

**Setup.** A real ``aisle router`` and a real gateway (``aisle gateway``: uvicorn, its own
SQLite file in a temporary folder, its own site key, 127.0.0.1 ports). **No fleet manager
runs**: every order is stored and published on the bus, and stays ``accepted``; what is
measured is the gateway's own intake (validation, the durable write with
``synchronous=FULL``, the bus hand-off, the live stream), with the open-order list at its
largest (every order stays open).

**Measured.** ``orders`` POSTs of ``{"rack": ...}`` (random racks of the default layout), each
with its own ``Idempotency-Key``, from ``concurrency`` concurrent clients (one asyncio
client, HTTP/1.1 keep-alive); a request that fails on the connection or with a 5xx is
retried with the same key, so a retry can never store an order twice. Latency of each POST
(first try to final answer): p50/p99/max, and the burst's orders per second. Meanwhile a
separate client GETs ``/v1/orders?limit=50`` back to back (``/v1/orders/{id}`` for a stored
order on every other request); their latency during the burst is compared with the same
GETs on the idle gateway just before it (the **baseline in the same run**).

**Checked.** Every POST got a 202 with an order id; the ids are distinct; paging through
``GET /v1/orders`` lists each of them exactly once, and the database file holds exactly
``orders`` API orders with those ids (read directly with sqlite3).

Run: ``python -m benchmarks rest_burst`` (10,000 orders, concurrency 32; a minute or two), or
``python -m benchmarks.rest_burst --orders 500`` for a short one; options also read
``AISLE_BURST_<OPTION>``. Writes ``benchmarks/results/rest_burst.json`` (``--out`` elsewhere).
"""

from __future__ import annotations

import asyncio
import json
import random
import secrets
import sqlite3
import statistics
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from benchmarks.common import calibrate, parse_dataclass_options, write_result
from benchmarks.scale import Child, _spawn, _stop, proc_memory_mb
from services.common.layout import load_layout
from services.common.net import free_port, wait_for_port

NAME = "rest_burst"
IDLE_GETS = 200
"""GETs on the idle gateway (the baseline)."""
RETRIES = 5


@dataclass(slots=True)
class Options:
    """What one invocation measures."""

    orders: int = 10_000
    concurrency: int = 32
    seed: int = 3
    out: str = ""


def parse_options(argv: list[str] | None = None) -> Options:
    """Options from the command line, defaulting to ``AISLE_BURST_<NAME>`` variables."""
    return parse_dataclass_options(
        Options, "AISLE_BURST_", "python -m benchmarks.rest_burst", __doc__, argv
    )


def _quantiles_ms(seconds: list[float]) -> dict[str, float | int | None]:
    if not seconds:
        return {"count": 0, "p50": None, "p99": None, "max": None}
    ordered = sorted(s * 1000 for s in seconds)

    def at(q: float) -> float:
        return round(ordered[min(len(ordered) - 1, int(q * len(ordered)))], 2)

    return {
        "count": len(ordered),
        "p50": at(0.50),
        "p99": at(0.99),
        "max": round(ordered[-1], 2),
        "mean": round(statistics.fmean(ordered), 2),
    }


async def _post_all(
    client: httpx.AsyncClient, racks: list[str], concurrency: int
) -> tuple[list[str], list[float], dict[str, int]]:
    """POST one order per rack entry; (order ids, latencies, outcome counts)."""
    ids: list[str] = [""] * len(racks)
    latencies: list[float] = [0.0] * len(racks)
    outcomes: dict[str, int] = {"retries": 0, "failed": 0}
    next_index = iter(range(len(racks)))

    async def worker() -> None:
        for i in next_index:
            key = uuid.uuid4().hex
            started = time.perf_counter()
            for attempt in range(RETRIES):
                try:
                    response = await client.post(
                        "/v1/orders", json={"rack": racks[i]}, headers={"Idempotency-Key": key}
                    )
                except httpx.TransportError:
                    outcomes["retries"] += 1
                    await asyncio.sleep(0.05 * (attempt + 1))
                    continue
                if response.status_code >= 500:
                    outcomes["retries"] += 1
                    await asyncio.sleep(0.05 * (attempt + 1))
                    continue
                if response.status_code == 202:
                    ids[i] = response.json()["id"]
                else:
                    outcomes[f"http_{response.status_code}"] = (
                        outcomes.get(f"http_{response.status_code}", 0) + 1
                    )
                break
            else:
                outcomes["failed"] += 1
            latencies[i] = time.perf_counter() - started

    await asyncio.gather(*(worker() for _ in range(concurrency)))
    return ids, latencies, outcomes


async def _get_loop(
    client: httpx.AsyncClient, known: list[str], stop: asyncio.Event, limit: int | None = None
) -> list[float]:
    """GET the order listing (and one order, every other time) until ``stop`` or ``limit``."""
    latencies: list[float] = []
    n = 0
    while not stop.is_set() and (limit is None or n < limit):
        path = "/v1/orders?limit=50"
        if n % 2 and known:
            path = f"/v1/orders/{known[n % len(known)]}"
        started = time.perf_counter()
        response = await client.get(path)
        latencies.append(time.perf_counter() - started)
        if response.status_code != 200:
            raise RuntimeError(f"GET {path}: {response.status_code} {response.text[:200]}")
        n += 1
        await asyncio.sleep(0)
    return latencies


async def _list_every_id(client: httpx.AsyncClient) -> list[str]:
    """Every order id, paging through ``GET /v1/orders`` (500 a page)."""
    found: list[str] = []
    offset: int | None = 0
    while offset is not None:
        response = await client.get("/v1/orders", params={"limit": 500, "offset": offset})
        response.raise_for_status()
        page = response.json()
        found += [item["id"] for item in page["items"]]
        offset = page["next_offset"]
    return found


async def _run(base_url: str, token: str, options: Options) -> dict[str, Any]:
    rng = random.Random(options.seed)
    rack_ids = sorted(load_layout("default").racks)
    racks = [rng.choice(rack_ids) for _ in range(options.orders)]
    limits = httpx.Limits(max_connections=options.concurrency + 4)
    timeout = httpx.Timeout(60.0)
    auth = {"Authorization": f"Bearer {token}"}
    async with (
        httpx.AsyncClient(
            base_url=base_url, headers=auth, limits=limits, timeout=timeout
        ) as poster,
        httpx.AsyncClient(base_url=base_url, timeout=timeout) as getter,
    ):
        seed_ids, _, _ = await _post_all(poster, racks[:1], 1)  # something to GET by id
        idle = await _get_loop(getter, seed_ids, asyncio.Event(), limit=IDLE_GETS)
        stop = asyncio.Event()
        gets = asyncio.create_task(_get_loop(getter, seed_ids, stop))
        started = time.perf_counter()
        ids, post_latencies, outcomes = await _post_all(poster, racks[1:], options.concurrency)
        burst_s = time.perf_counter() - started
        stop.set()
        during = await gets
        listed = await _list_every_id(getter)
    all_ids = seed_ids + ids
    return {
        "ids": all_ids,
        "listed": listed,
        "burst_s": burst_s,
        "post_latencies": post_latencies,
        "outcomes": outcomes,
        "idle_get": idle,
        "burst_get": during,
    }


def _database_ids(path: Path) -> list[str]:
    with sqlite3.connect(path) as conn:
        return [row[0] for row in conn.execute("SELECT id FROM orders WHERE source = 'api'")]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the burst against a fresh gateway and write the result file."""
    options = parse_options(argv)
    calibration = calibrate()
    with tempfile.TemporaryDirectory(prefix="aisle-burst-") as tmp:
        workdir = Path(tmp)
        router_port, http_port = free_port(), free_port()
        endpoint = f"tcp/127.0.0.1:{router_port}"
        token = secrets.token_hex(16)
        db_path = workdir / "gateway.db"
        env = {
            "AISLE_SITE": f"burst{secrets.token_hex(4)}",
            "AISLE_CONNECT": endpoint,
            "AISLE_LOG_LEVEL": "WARNING",
            "AISLE_API_TOKEN": token,
            "AISLE_DATABASE_URL": f"sqlite:///{db_path}",
            "AISLE_PORT": str(http_port),
        }
        router = _spawn("router", ["router", "--listen", endpoint], workdir, env)
        children: list[Child] = []
        try:
            wait_for_port(router_port, 20.0)
            gateway = _spawn("gateway", ["gateway"], workdir, env)
            children.append(gateway)
            wait_for_port(http_port, 60.0)
            run = asyncio.run(_run(f"http://127.0.0.1:{http_port}", token, options))
            memory = proc_memory_mb(gateway.proc.pid)
        finally:
            _stop(children)
            _stop([router])
        stored = _database_ids(db_path)
    ids = run["ids"]
    accepted = [i for i in ids if i]
    expected = options.orders
    checks = {
        "all_accepted": len(accepted) == expected,
        "ids_distinct": len(set(accepted)) == len(accepted),
        "listed_once_each": sorted(run["listed"]) == sorted(accepted),
        "stored_once_each": sorted(stored) == sorted(accepted),
    }
    post = _quantiles_ms(run["post_latencies"])
    idle, during = _quantiles_ms(run["idle_get"]), _quantiles_ms(run["burst_get"])
    rate = round((expected - 1) / run["burst_s"], 1)
    data = {
        "summary": (
            f"{expected} orders, concurrency {options.concurrency}: {rate}/s, "
            f"POST p50 {post['p50']} ms p99 {post['p99']} ms; GET p50 idle {idle['p50']} ms "
            f"vs burst {during['p50']} ms (p99 {idle['p99']} vs {during['p99']}); "
            f"checks {'ok' if all(checks.values()) else 'FAILED'}"
        ),
        "fleet_running": False,
        "orders": expected,
        "concurrency": options.concurrency,
        "burst_s": round(run["burst_s"], 2),
        "orders_per_s": rate,
        "post_latency_ms": post,
        "get_latency_ms": {"idle": idle, "during_burst": during},
        "outcomes": run["outcomes"],
        "accepted": len(accepted),
        "listed": len(run["listed"]),
        "stored": len(stored),
        "checks": checks,
        "gateway_memory_mb": memory,
        "calibration": calibration,
    }
    if options.out:
        Path(options.out).write_text(json.dumps(data, indent=1) + "\n")
    else:
        write_result(NAME, data)
    print(data["summary"], flush=True)
    if not all(checks.values()):
        raise SystemExit(f"rest_burst: checks failed: {checks}")
    return data


if __name__ == "__main__":
    main()
