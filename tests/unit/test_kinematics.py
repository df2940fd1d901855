import itertools
import math

import networkx as nx
from hypothesis import example, given
from hypothesis import strategies as st

from services.common.kinematics import run_times, time_to_cover, timed_plan
from services.common.layout import RobotLimits, load_layout
from services.common.resources import ResourceGraph
from services.sim.robots import validate_plan

LIMITS = RobotLimits()


def test_long_run_is_trapezoidal():
    # 10 m: 3 s to reach 1.5 m/s over 2.25 m, 2.25 m to brake, 5.5 m cruise at 1.5 m/s.
    assert math.isclose(time_to_cover(10.0, 10.0, LIMITS), 3 + 5.5 / 1.5 + 3)
    assert math.isclose(time_to_cover(2.25, 10.0, LIMITS), 3.0)


def test_a_run_below_float_resolution_takes_no_time():
    assert time_to_cover(5e-324, 5e-324, LIMITS) == 0.0


def test_short_run_is_triangular():
    # 1 m rest to rest at 0.5 m/s²: peak sqrt(0.5) m/s after 0.5 m, 2 * sqrt(2) s in all.
    assert math.isclose(time_to_cover(1.0, 1.0, LIMITS), 2 * math.sqrt(2))
    assert math.isclose(time_to_cover(0.5, 1.0, LIMITS), math.sqrt(2))


@given(st.floats(0.1, 60.0), st.lists(st.floats(0.0, 1.0), min_size=2, max_size=20))
@example(total=1.0, fractions=[0.0, 5e-324])  # hypothesis 6.177 found it: a subnormal arc
def test_times_are_monotone_and_never_faster_than_top_speed(total, fractions):
    arc = sorted(f * total for f in fractions)
    times = run_times(arc, LIMITS)
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(times))
    for (s0, t0), (s1, t1) in zip(
        zip(arc, times, strict=True), zip(arc[1:], times[1:], strict=True), strict=False
    ):
        assert s1 - s0 <= LIMITS.max_speed * (t1 - t0) + 1e-6


def test_timed_plan_is_valid_for_the_simulator():
    layout = load_layout("default")
    graph = ResourceGraph.from_layout(layout)
    start = sorted(layout.chargers)[0]
    path = nx.shortest_path(layout.robot_graph(), start, "n7_3")[:6]
    plan = timed_plan(layout, path, 1000, robot_id="r", plan_id="p", actions={5: 2})
    active = validate_plan(plan, graph, start, None)
    assert active.node_ids == path
    assert plan.steps[0].enter_ms == 1000
    assert plan.steps[-1].exit_ms - plan.steps[-1].enter_ms == 3000  # the lift
