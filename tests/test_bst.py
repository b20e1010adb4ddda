"""Boustrophedon baseline (agents/planning/bst.py): shape, step length, containment, coverage, budget fit,
orientation, fleet strips."""

import math

import numpy as np
import pytest

from agents.planning.bst import boustrophedon, bst_angle, bst_pattern, fleet_strips
from agents.planning.region import Region
from field.box import PAPER_BOX, Box

BOX = PAPER_BOX
START = np.array([-149.0, 16.0])
ANGLES = [0.0, 0.3, math.pi / 4, 1.2, math.pi / 2, 2.5]


def grid_points(box, n=60):
    lo = np.linspace(box.lon_min, box.lon_max, n)
    la = np.linspace(box.lat_min, box.lat_max, n)
    return np.stack(np.meshgrid(lo, la), axis=-1).reshape(-1, 2)


def nearest_dist(pts, path):
    return np.sqrt(((pts[:, None, :] - path[None, :, :]) ** 2).sum(axis=2).min(axis=1))


@pytest.mark.parametrize("angle", ANGLES)
def test_shape_steps_and_containment(angle):
    P = boustrophedon(BOX, START, 350, step=1.0, angle=angle)
    assert P.shape == (350, 2)
    steps = np.hypot(*np.diff(np.vstack([START, P]), axis=0).T)
    assert steps.max() <= 1.0 + 1e-9
    assert steps.mean() > 0.9  # it spends its budget moving (chords at turns are a bit shorter)
    assert BOX.contains(P).all()


@pytest.mark.parametrize("angle", ANGLES)
def test_covers_the_box_within_the_lane_spacing(angle):
    pat = bst_pattern(BOX, START, 350, 1.0, angle)
    P = boustrophedon(BOX, START, 350, 1.0, angle)
    d = nearest_dist(grid_points(BOX), P)
    assert d.max() <= pat.spacing
    assert pat.spacing < 3.5  # the paper box at budget 350 affords a dozen-odd lanes


@pytest.mark.parametrize("angle", ANGLES)
def test_pattern_fits_the_budget_closely(angle):
    budget = 350
    pat = bst_pattern(BOX, START, budget, 1.0, angle)
    assert pat.transit + pat.length <= budget
    # one more lane would not fit: what is left is less than a lane plus a turn (box diagonal)
    assert budget - (pat.transit + pat.length) < math.hypot(26, 26) + pat.spacing
    more = bst_pattern(BOX, START, 2 * budget, 1.0, angle)
    assert more.n_lanes > pat.n_lanes and more.spacing < pat.spacing


def test_transit_enters_at_the_nearest_lane_end():
    pat = bst_pattern(BOX, START, 350, 1.0, 0.0)
    corners = np.array([[BOX.lon_min, BOX.lat_min], [BOX.lon_max, BOX.lat_min], [BOX.lon_min, BOX.lat_max], [BOX.lon_max, BOX.lat_max]])
    # axis-aligned lanes start next to the bottom-left corner, which is nearest to START
    entry = pat.vertices[0]
    assert np.argmin(np.hypot(*(corners - entry).T)) == 0
    assert pat.transit == pytest.approx(np.hypot(*(entry - START)))


def test_short_pattern_is_retraced_in_reverse():
    small = Box(-140.0, -136.0, 20.0, 24.0)
    start = np.array([-139.0, 21.0])
    pat = bst_pattern(small, start, 300, 1.0, 0.0)
    assert pat.transit + pat.length < 300  # lanes stop at half-step spacing: budget left over
    P = boustrophedon(small, start, 300, 1.0, 0.0)
    assert P.shape == (300, 2) and small.contains(P).all()
    assert np.hypot(*np.diff(P, axis=0).T).max() <= 1.0 + 1e-9
    # every position lies on the pattern polyline
    V = pat.vertices
    a, b = V[:-1], V[1:]
    ab = b - a
    t = np.clip((((P[:, None, :] - a) * ab).sum(-1)) / (ab * ab).sum(-1), 0, 1)
    dseg = np.hypot(*(P[:, None, :] - (a + t[..., None] * ab)).transpose(2, 0, 1)).min(axis=1)
    beyond = np.arange(1, 301) > pat.transit
    assert dseg[beyond].max() < 1e-9
    # and the walk comes back toward the entry after the first pass
    k = int(math.ceil(pat.transit + pat.length)) + int(pat.length // 2)
    assert np.hypot(*(P[k] - V[0])) < np.hypot(*(V[-1] - V[0]))


def test_angle_matters_and_is_drawn_in_range():
    a = boustrophedon(BOX, START, 350, 1.0, 0.0)
    b = boustrophedon(BOX, START, 350, 1.0, math.pi / 3)
    assert np.hypot(*(a - b).T).mean() > 2.0
    angles = [bst_angle(np.random.default_rng(s)) for s in range(200)]
    assert min(angles) >= 0.0 and max(angles) < math.pi
    assert np.std(angles) > 0.7  # uniform on [0, pi) has std 0.907
    assert bst_angle(np.random.default_rng(5)) == bst_angle(np.random.default_rng(5))


def test_stays_in_a_voronoi_cell():
    gens = np.array([[-150.0, 14.0], [-135.0, 15.0], [-148.0, 30.0], [-134.0, 31.0]])
    for owner in range(4):
        cell = Region(BOX, gens, owner=owner)
        for angle in (0.0, 0.7, 2.0):
            P = boustrophedon(cell, gens[owner], 130, 1.0, angle)
            assert P.shape == (130, 2)
            assert cell.contains(P).all()
            assert np.hypot(*np.diff(P, axis=0).T).max() <= 1.0 + 1e-9


@pytest.mark.parametrize("angle", [0.0, 0.4, math.pi / 2, 2.2])
def test_fleet_strips_split_the_box_evenly_and_in_order(angle):
    starts = np.array([[-145.0, 12.0], [-152.0, 11.0], [-148.0, 10.0], [-140.0, 13.0]])
    strips = fleet_strips(BOX, starts, angle)
    assert len(strips) == 4
    g = grid_points(BOX, 120)
    masks = np.array([s.contains(g) for s in strips])
    assert masks.any(axis=0).all()  # the strips cover the box
    assert (masks.sum(axis=0) <= 2).all()  # and overlap only on shared boundaries
    np.testing.assert_allclose(masks.mean(axis=1), 0.25, atol=0.02)  # equal areas
    # strip order across the lane normal follows the robots' starts
    v = np.array([-math.sin(angle), math.cos(angle)])
    centre = np.array([(g[m] @ v).mean() for m in masks])
    assert (np.argsort(centre) == np.argsort(starts @ v, kind="stable")).all()
    for rid, s in enumerate(strips):
        P = boustrophedon(s, starts[rid], 130, 1.0, angle)
        inside = s.contains(P)
        # after the transit from its start the robot stays in its strip
        first = int(np.argmax(inside))
        assert inside[first:].all()


def test_bad_input_raises():
    with pytest.raises(ValueError):
        boustrophedon(BOX, START, 0)
    with pytest.raises(ValueError):
        boustrophedon(BOX, [np.nan, 1.0], 10)
    with pytest.raises(ValueError):
        boustrophedon(BOX, START, 10, step=0.0)
    empty = Region(BOX, np.array([[-140.0, 20.0], [-140.0, 20.0]]), owner=1)  # tie: cell 0 takes all
    with pytest.raises(ValueError):
        boustrophedon(empty, START, 10)
    with pytest.raises(ValueError):
        fleet_strips(BOX, np.zeros((0, 2)), 0.0)
