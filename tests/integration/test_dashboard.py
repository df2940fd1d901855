"""The dashboard in headless Chromium (Debian's ``chromium`` driven through its
``chromium-driver`` by selenium): over the real stack the page goes live, draws every robot
where the simulator says it is, and shows them moving (a screenshot is saved in
``build/test-artifacts/dashboard.png``); fed 200 robots at the simulator's rate it keeps its
drawing within a 60 Hz frame (the timings go to ``build/test-artifacts/dashboard-200.json``).

Skipped, with the reason, when Chromium, chromedriver or selenium is not installed.
"""

from __future__ import annotations

import json
import math
import shutil
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from services.common.bus import Bus, QoS, open_session, zenoh_config
from services.common.keys import Keys
from services.common.layout import load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.settings import ServiceSettings
from tests.conftest import REPO, aisle_cmd, free_port, spawn, stop, wait_for_port
from tests.integration.test_gateway import AUTH, ready, start_gateway, wait_until

pytestmark = pytest.mark.integration

ARTIFACTS = REPO / "build" / "test-artifacts"
FRAME_BUDGET_MS = 1000 / 60
"""One frame at 60 Hz: a draw that fits in it leaves the page smooth."""

# Run in the page after its own script: draws the current state now, then reads back, for
# each robot, the canvas pixel at its centre and the colour its mode should have there.
ROBOT_PIXELS_JS = """
draw();
const found = [];
for (const r of state.robots) {
  const [x, y] = px(r.x, r.y);
  const d = ctx.getImageData(Math.round(x), Math.round(y), 1, 1).data;
  found.push({id: r.id, x: r.x, y: r.y, rgb: [d[0], d[1], d[2]],
              want: MODE_COLOUR[r.mode] || "#607d8b"});
}
return found;
"""

# Wraps the page's draw() to time every call the stream causes, and records the interval
# between animation frames and any long task (over 50 ms) the browser reports, for
# ``seconds``; then times 100 draws of the same state back to back.
MEASURE_JS = """
const done = arguments[arguments.length - 1];
const seconds = arguments[0];
const perf = {draws: [], frames: [], longtasks: [], robots: []};
const original = draw;
draw = function () {
  const t0 = performance.now();
  original();
  perf.draws.push(performance.now() - t0);
  perf.robots.push(state.robots.length);
};
new PerformanceObserver((list) => {
  for (const e of list.getEntries()) perf.longtasks.push(e.duration);
}).observe({type: "longtask"});
const start = performance.now();
let last = start;
function tick(now) {
  perf.frames.push(now - last);
  last = now;
  if (now - start < seconds * 1000) requestAnimationFrame(tick);
  else {
    draw = original;
    perf.bench = [];  // then the same state drawn 100 times back to back
    for (let i = 0; i < 100; i++) {
      const t0 = performance.now();
      original();
      perf.bench.push(performance.now() - t0);
    }
    done(perf);
  }
}
requestAnimationFrame(tick);
"""


def _chromium() -> Any:
    """A headless Chromium session (skips the test when the pieces are missing)."""
    browser, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if browser is None or driver is None:
        pytest.skip(
            "the dashboard test needs Debian's Chromium and its driver: "
            "apt-get install chromium chromium-driver"
        )
    try:
        from selenium import webdriver
    except ImportError:
        pytest.skip("the dashboard test needs selenium: pip install selenium")
    options = webdriver.ChromeOptions()
    options.binary_location = browser
    for argument in (
        "--headless=new",
        "--no-sandbox",  # runs as root in CI containers
        "--disable-dev-shm-usage",
        "--window-size=1400,950",
        "--hide-scrollbars",
    ):
        options.add_argument(argument)
    # An explicit driver path: selenium then never tries to download one.
    session = webdriver.Chrome(options=options, service=webdriver.ChromeService(driver))
    session.set_script_timeout(60)
    return session


@pytest.fixture
def browser() -> Iterator[Any]:
    """A headless Chromium, closed after the test."""
    session = _chromium()
    try:
        yield session
    finally:
        session.quit()


def _open_dashboard(browser: Any, base: str) -> None:
    """Load ``/`` and wait until the stream is live and robots have arrived."""
    browser.get(base + "/")
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        live = browser.execute_script(
            "return document.getElementById('conn').textContent === 'live'"
            " && state.layout !== null && state.robots.length > 0"
        )
        if live:
            return
        time.sleep(0.2)
    raise AssertionError("the dashboard never went live with robots")


def _hex(colour: str) -> tuple[int, int, int]:
    return int(colour[1:3], 16), int(colour[3:5], 16), int(colour[5:7], 16)


def _drawn(pixels: list[dict[str, Any]]) -> list[str]:
    """The robots whose centre pixel has their mode's colour."""
    return [
        p["id"]
        for p in pixels
        if all(abs(a - b) <= 8 for a, b in zip(p["rgb"], _hex(p["want"]), strict=True))
    ]


def test_the_dashboard_shows_the_robots_moving(router, site, tmp_path, browser):
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    fleet = spawn(aisle_cmd("fleet", "--connect", router, "--site", site))
    gateway = start_gateway(router, site, port, tmp_path / "gateway.db")
    procs = [fleet, gateway]
    try:
        wait_for_port(port, timeout=20)
        wait_until("the gateway to be ready", lambda: ready(base), 20, *procs)
        sim_args = ["--connect", router, "--site", site, "--speed", "4", "--humans", "1"]
        procs.append(spawn(aisle_cmd("sim", *sim_args)))
        wait_until("robots on the bus", lambda: httpx.get(f"{base}/v1/robots").json(), 20, *procs)
        for rack in ("R010", "R075", "R120", "R033"):
            response = httpx.post(f"{base}/v1/orders", json={"rack": rack}, headers=AUTH)
            assert response.status_code == 202, response.text
        _open_dashboard(browser, base)

        first = browser.execute_script(ROBOT_PIXELS_JS)
        drawn = _drawn(first)
        assert len(first) == 20, "every robot of the simulator is on the page"
        assert len(drawn) >= 0.9 * len(first), ("robots not drawn at their place", first)

        def moved() -> list[str]:
            now = {p["id"]: p for p in browser.execute_script(ROBOT_PIXELS_JS)}
            return [
                p["id"]
                for p in first
                if math.dist((p["x"], p["y"]), (now[p["id"]]["x"], now[p["id"]]["y"])) > 1.0
            ]

        movers = wait_until("robots moving on the page", moved, 40, *procs)
        later = browser.execute_script(ROBOT_PIXELS_JS)
        assert len(_drawn(later)) >= 0.9 * len(later), "drawn at their new places too"
        clock = browser.find_element("id", "clock").text
        assert clock.startswith("sim ") and float(clock.split()[1]) > 0, clock
        rows = browser.find_elements("css selector", "#orders tbody tr")
        assert len(rows) >= 4, "the order table lists the orders placed"
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        assert browser.save_screenshot(str(ARTIFACTS / "dashboard.png"))
        assert movers
        logs = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
        assert not logs, logs
    finally:
        outputs = [stop(p) for p in reversed(procs)]
    assert all("Traceback" not in out for out in outputs), [o[-2000:] for o in outputs]


def _robot_states(layout_nodes: list[Any], count: int, seq: int) -> pb.RobotStates:
    """``count`` robots on a loop through the layout's nodes, a step further each ``seq``."""
    modes = [pb.ROBOT_MODE_BUSY, pb.ROBOT_MODE_FREE, pb.ROBOT_MODE_IDLE]
    robots = []
    for i in range(count):
        a = layout_nodes[(i * 7 + seq // 10) % len(layout_nodes)]
        b = layout_nodes[(i * 7 + seq // 10 + 1) % len(layout_nodes)]
        f = (seq % 10) / 10
        robots.append(
            pb.RobotState(
                id=f"r{i:03d}",
                pose=pb.Pose2D(x=a.x + f * (b.x - a.x), y=a.y + f * (b.y - a.y)),
                mode=modes[i % 3],
                carried_rack="R001" if i % 4 == 0 else "",
                sim_ms=seq * 100,
            )
        )
    return pb.RobotStates(seq=seq, sim_ms=seq * 100, robots=robots)


def _plans(layout_nodes: list[Any], count: int, steps: int) -> list[pb.TimedPlan]:
    """A plan of ``steps`` nodes for each robot, as the fleet manager would publish."""
    return [
        pb.TimedPlan(
            plan_id=f"p{i}",
            robot_id=f"r{i:03d}",
            steps=[
                pb.PlanStep(resource=layout_nodes[(i * 7 + k) % len(layout_nodes)].id)
                for k in range(steps)
            ],
        )
        for i in range(count)
    ]


def test_the_dashboard_draws_200_robots_within_a_frame(router, site, tmp_path, browser):
    """A stand-in simulator publishes 200 robots (each with a 30-step plan) every 100 ms,
    as the real one does; the page's draw() is timed in the browser for 8 s."""
    count, seconds = 200, 8.0
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    gateway = start_gateway(router, site, port, tmp_path / "gateway.db")
    session = open_session(zenoh_config(ServiceSettings(site=site, connect=[router])))
    stop_publishing = threading.Event()
    nodes = sorted(load_layout("default").nodes.values(), key=lambda n: n.id)

    def publish() -> None:
        bus = Bus(session, Keys(site))
        plans = _plans(nodes, count, 30)
        seq = 0
        while not stop_publishing.is_set():
            seq += 1
            if seq % 20 == 1:  # plans are kept; sent again for a page that joins late
                for plan in plans:
                    bus.publish(bus.keys.plan(plan.robot_id), plan, QoS.COMMAND)
            bus.publish(bus.keys.robot_states(), _robot_states(nodes, count, seq), QoS.STREAM)
            stop_publishing.wait(0.1)

    publisher = threading.Thread(target=publish, name="stand-in sim", daemon=True)
    try:
        wait_for_port(port, timeout=20)
        wait_until("the gateway to be ready", lambda: ready(base), 20, gateway)
        publisher.start()
        wait_until(
            "200 robots with plans",
            lambda: (
                (robots := httpx.get(f"{base}/v1/robots").json())
                and len(robots) == count
                and all(r["plan"] for r in robots)
            ),
            20,
            gateway,
        )
        _open_dashboard(browser, base)
        perf = browser.execute_async_script(MEASURE_JS, seconds)
        pixels = browser.execute_script(ROBOT_PIXELS_JS)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        browser.save_screenshot(str(ARTIFACTS / "dashboard-200.png"))
    finally:
        stop_publishing.set()
        if publisher.is_alive():
            publisher.join(timeout=5)
        session.close()
        out = stop(gateway)
    assert "Traceback" not in out, out[-3000:]

    draws, frames, bench = sorted(perf["draws"]), sorted(perf["frames"]), sorted(perf["bench"])
    summary = {
        "robots": count,
        "plan_steps": 30,
        "seconds": seconds,
        "draws": len(draws),
        "draw_ms_median": round(draws[len(draws) // 2], 2),
        "draw_ms_p95": round(draws[int(0.95 * (len(draws) - 1))], 2),
        "draw_ms_max": round(draws[-1], 2),
        "back_to_back_draw_ms_median": round(bench[len(bench) // 2], 2),
        "back_to_back_draw_ms_p95": round(bench[int(0.95 * (len(bench) - 1))], 2),
        "frame_interval_ms_median": round(frames[len(frames) // 2], 2),
        "frame_interval_ms_p95": round(frames[int(0.95 * (len(frames) - 1))], 2),
        "long_tasks": len(perf["longtasks"]),
        "long_task_ms_max": round(max(perf["longtasks"], default=0), 1),
    }
    (ARTIFACTS / "dashboard-200.json").write_text(json.dumps(summary, indent=2) + "\n")
    print("dashboard with 200 robots:", json.dumps(summary))
    assert len(pixels) == count and min(perf["robots"]) == count
    assert len(_drawn(pixels)) >= 0.8 * count, "the robots are drawn"
    # at 5 stream updates a second over 8 s: most updates were drawn
    assert len(draws) >= 0.6 * 5 * seconds, summary
    # The typical draw fits in a frame; the slow ones in three. Measured with other work on
    # the machine, the tail is mostly waiting for a CPU (docs/gateway.md, "The dashboard").
    assert summary["draw_ms_median"] < FRAME_BUDGET_MS, summary
    assert summary["draw_ms_p95"] < 3 * FRAME_BUDGET_MS, summary
