"""The geometric floor of the detection times (field/floor.py), on cases checked by hand."""

import math

import pytest

from field.floor import detection_floor, path_length


def test_one_robot_on_a_line():
    # hotspots 5 and 10 units east, radius 1: within 1 of the first after 4 units (t = 4), of
    # the second after 9 (the path touches the first disc on the way); the far one alone: 9
    assert path_length((0, 0), [(5, 0), (10, 0)], 1.0) == pytest.approx(9.0)
    assert detection_floor([(0, 0)], [(5, 0), (10, 0)], 1.0) == {1: 4, 2: 9}
    # radius 2: 3 and 8
    assert detection_floor([(0, 0)], [(5, 0), (10, 0)], 2.0) == {1: 3, 2: 8}


def test_a_bend_and_a_split_between_robots():
    # from (0, 0) via the disc around (0, 5) to the one around (5, 5): the touch points bend the path;
    # the optimum is below the greedy 4 + (sqrt(26) - 1) and above the straight-line bound sqrt(50) - 1
    L = path_length((0, 0), [(0, 5), (5, 5)], 1.0)
    assert math.sqrt(50) - 1 < L < 4 + math.sqrt(26) - 1
    assert L == pytest.approx(7.7014783, abs=1e-5)  # scipy SLSQP on the same convex problem
    assert detection_floor([(0, 0)], [(0, 5), (5, 5)], 1.0) == {1: 4, 2: 8}
    # a second robot at (10, 5) takes the east hotspot in 4 steps: both detected at t = 4
    assert detection_floor([(0, 0), (10, 5)], [(0, 5), (5, 5)], 1.0) == {1: 4, 2: 4}


def test_a_start_inside_the_radius_detects_at_the_first_measurement():
    assert detection_floor([(0, 0), (3, 0)], [(0.5, 0), (30, 0)], 1.0, step=2.0) == {1: 1, 2: 13}  # (27 - 1) / 2


def test_the_reconstructed_fleet_floor():
    """The 4-robot cluster of agents/plan/setups.py on the synthetic field: 6/16/17/23
    steps at 1 degree, 5/15/16/22 at 2 (the paper's 4.6 and 11.4 for 1 and 2 hotspots are below)."""
    from agents.plan.config import MissionConfig
    from agents.plan.setups import default_starts
    from field.spec import load_field

    fld = load_field("synthetic")
    starts = default_starts(MissionConfig(robots=4).validated(), fld.box)
    assert detection_floor(starts, fld.hotspots(4), 1.0) == {1: 6, 2: 16, 3: 17, 4: 23}
    assert detection_floor(starts, fld.hotspots(4), 2.0) == {1: 5, 2: 15, 3: 16, 4: 22}
