"""The mission configuration loader (agents/plan/config.py): property-based, as every process loads it."""

import json

from hypothesis import given, settings
from hypothesis import strategies as st

from agents.plan.config import ConfigError, MissionConfig

FIELDS = [f for f in MissionConfig.__dataclass_fields__]
json_scalar = st.none() | st.booleans() | st.integers(-10**20, 10**20) | st.floats(allow_nan=True) | st.text(max_size=8)
json_value = st.recursive(json_scalar, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c,
                                                                                             max_size=4), max_leaves=10)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(FIELDS) | st.text(max_size=8), json_value, max_size=8))
def test_any_dict_gives_a_config_or_a_one_line_config_error(d):
    try:
        cfg = MissionConfig.from_dict(d)
    except ConfigError as e:
        assert "\n" not in str(e) and str(e)
        return
    # whatever was accepted is a valid, self-consistent configuration that round-trips exactly
    assert cfg.n_steps >= 1 and cfg.robots >= 1 and cfg.epoch_steps >= 1
    assert MissionConfig.from_json(cfg.to_json()) == cfg


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_any_bytes_as_a_config_file_never_raise_anything_else(raw):
    try:
        MissionConfig.from_json(raw.decode("utf-8", errors="replace"))
    except ConfigError as e:
        assert "\n" not in str(e)


@given(st.integers(1, 64), st.integers(1, 1000), st.integers(1, 50), st.integers(0, 2**31))
def test_valid_configs_round_trip(robots, budget, epoch, seed):
    cfg = MissionConfig(robots=robots, budget=budget, epoch_steps=epoch, seed=seed).validated()
    assert MissionConfig.from_json(cfg.to_json()) == cfg
    assert json.loads(cfg.to_json())["robots"] == robots


def test_rollout_defaults_per_mission_kind():
    """The fleet's rollout reading chosen by the study on seeds 0..14 (docs/science.md): rollouts
    of the epoch's remaining steps, redrawn at the cell's walls; one robot's (Table I under each
    reading): the mission's remaining budget, ending at the box's edge. Given values are kept."""
    from agents.plan.config import MissionConfig

    one = MissionConfig(robots=1).validated()
    fleet = MissionConfig(robots=4).validated()
    assert (one.rollout_horizon, one.rollout_boundary) == ("mission", "stop")
    assert (fleet.rollout_horizon, fleet.rollout_boundary) == ("epoch", "redraw")
    given = MissionConfig(robots=4, rollout_horizon="mission", rollout_boundary="stop").validated()
    assert (given.rollout_horizon, given.rollout_boundary) == ("mission", "stop")
    assert MissionConfig.from_json(fleet.to_json()).rollout_horizon == "epoch"
