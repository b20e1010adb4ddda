"""The one validation vocabulary (field/validation.py: intervals, options) and the one (N, 2)
points validator, which the world, the GP, regions and partitions share: each check and its
words, and every former validator now agreeing on empty and non-finite input."""

import math

import numpy as np
import pytest

from field.validation import PROBABILITY, Interval, Options, as_points


@pytest.mark.parametrize("c, good, bad, words", [
    (Interval(int, 1, 64), [1, 64, 7], [0, 65, 3.0, True, "3", None], "an integer in [1, 64]"),
    (Interval(int, 1), [1, 10**9], [0, -1, 1.5, False], "an integer >= 1"),
    (Interval(float, 0.0, 100.0, "right"), [100.0, 1e-9, 5], [0.0, 100.1, math.nan, math.inf, True],
     "a number in (0.0, 100.0]"),
    (Interval(float, 0.0, 1.0, "neither"), [0.5], [0.0, 1.0], "a number in (0.0, 1.0)"),
    (Interval(float, 0, None, "neither"), [1e-300, 1e300], [0, -1.0, math.inf, math.nan], "a positive number"),
    (Interval(float, 0, None, "left"), [0, 2.5], [-1e-9, math.inf], "a number >= 0"),
    (PROBABILITY, [0, 1, 0.3], [-0.1, 1.5, math.nan, True], "a probability in [0, 1]"),
    (Options(("mcts", "bst")), ["mcts", "bst"], ["x", None, ["mcts"], True], "one of mcts, bst"),
])
def test_constraints_hold_and_say_what_they_are(c, good, bad, words):
    assert all(c.holds(v) for v in good), [v for v in good if not c.holds(v)]
    assert not any(c.holds(v) for v in bad), [v for v in bad if c.holds(v)]
    assert c.describe() == words


def test_a_bad_constraint_is_refused():
    with pytest.raises(ValueError):
        Interval(str, 0, 1)
    with pytest.raises(ValueError):
        Interval(int, 0, 1, closed="open")


def test_configuration_faults_and_flags_speak_the_vocabulary():
    from agents.plan.config import ConfigError, MissionConfig
    from comms.faults import FaultConfigError, faults_from_dict

    with pytest.raises(ConfigError, match=r"^robots must be an integer in \[1, 64\], got 0$"):
        MissionConfig(robots=0).validated()
    with pytest.raises(ConfigError, match=r"^noise-pct must be a number in \(0.0, 100.0\], got 0$"):
        MissionConfig(noise_pct=0).validated()
    with pytest.raises(ConfigError, match=r"^planner must be one of mcts, bst, got 'astar'$"):
        MissionConfig(planner="astar").validated()
    with pytest.raises(FaultConfigError, match=r"^dropout: must be a probability in \[0, 1\], got 1.5$"):
        faults_from_dict({"dropout": 1.5})
    with pytest.raises(FaultConfigError, match=r"^bandwidth.preset: must be one of iridium-sbd, radio, got 'x'$"):
        faults_from_dict({"bandwidth": {"preset": "x"}})
    from agents.cli.args import probability as _prob

    with pytest.raises(Exception, match=r"expected a probability in \[0, 1\], got '2'"):
        _prob("2")


def test_points_shapes():
    assert as_points([1.0, 2.0]).shape == (1, 2)
    assert as_points([[1, 2], [3, 4]]).dtype == np.float64
    assert as_points([]).shape == (0, 2) and as_points(np.empty((0, 2))).shape == (0, 2)
    for bad in ([1.0, 2.0, 3.0], [[1.0, 2.0, 3.0]], np.zeros((2, 2, 2)), 5.0):
        with pytest.raises(ValueError, match=r"must have shape \(N, 2\)"):
            as_points(bad)
    with pytest.raises(ValueError, match="^generators must hold at least one point"):
        as_points([], "generators", nonempty=True)
    for bad in ([[np.nan, 0.0]], [[0.0, np.inf]], [-np.inf, 1.0]):
        with pytest.raises(ValueError, match="^pts must be finite"):
            as_points(bad, "pts")


def test_every_point_validator_of_the_house_agrees_on_empty_and_non_finite_input():
    """The box, the field, the kernel, regions and partitions: one rule (non-finite refused
    everywhere; empty taken where N = 0 means something, refused where a point is needed)."""
    from agents.gp.hyper import Hyper
    from agents.gp.kernel import se_kernel
    from agents.planning.partition import voronoi_labels
    from agents.planning.region import Region
    from field.box import PAPER_BOX
    from field.synthetic import SyntheticField

    h = Hyper(1.0, (1.0, 1.0), 0.1)
    nan = [[np.nan, 10.0]]
    ok = [[-150.0, 20.0]]
    calls = {
        "box.contains": lambda p: PAPER_BOX.contains(p),
        "box.clip": lambda p: PAPER_BOX.clip(p),
        "field.values": lambda p: SyntheticField().values(p),
        "kernel": lambda p: se_kernel(p, ok, h),
        "region.contains": lambda p: Region(PAPER_BOX, ok, 0).contains(p),
        "partition grid": lambda p: voronoi_labels(p, ok),
    }
    for name, f in calls.items():
        with pytest.raises(ValueError, match="must be finite"):
            f(nan)
    for name, f in calls.items():
        if name == "partition grid":
            with pytest.raises(ValueError, match="at least one point"):
                f(np.empty((0, 2)))
        else:
            assert len(f(np.empty((0, 2)))) == 0, name
    with pytest.raises(ValueError, match="generators must hold at least one point"):
        Region(PAPER_BOX, np.empty((0, 2)), 0)
    with pytest.raises(ValueError, match="generators must be finite"):
        voronoi_labels(ok, nan)
