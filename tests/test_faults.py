"""The seeded receiver-side fault model and its configuration (file and command line)."""

import random
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from comms.faults import (OUTCOMES, Burst, Delay, FaultConfig, FaultConfigError, FaultModel,
                          Partition, faults_from_dict, load_faults_toml, parse_id_at,
                          EXAMPLE_TOML, with_cli)

N = 4
LINKS = [(i, j) for i in range(N) for j in range(N) if i != j]


def _model(seed=7, n=N, **cfg):
    return FaultModel(faults_from_dict(cfg), seed, n)


# --------------------------------------------------------------------------- determinism

def test_decisions_do_not_depend_on_call_order():
    cfg = dict(dropout=0.2, burst={"p_gb": 0.2, "p_bg": 0.3, "loss_bad": 0.8},
               blackout={"1": 0.1}, delay={"k": 2, "p": 0.3})
    calls = [(i, j, e) for (i, j) in LINKS for e in range(60)]
    a, b = _model(**cfg), _model(**cfg)
    forward = {c: a.decide(*c) for c in calls}
    shuffled = calls[:]
    random.Random(0).shuffle(shuffled)
    backward = {c: b.decide(*c) for c in shuffled}
    assert forward == backward
    assert {d.outcome for d in forward.values()} >= {"deliver", "drop", "late", "blackout"}
    other = _model(seed=8, **cfg)
    assert any(other.decide(*c) != forward[c] for c in calls)


def test_no_faults_delivers_everything():
    m = FaultModel(FaultConfig(), 0, N)
    assert not m.config.active
    assert all(m.decide(i, j, e).outcome == "deliver" for (i, j) in LINKS for e in range(50))


@pytest.mark.parametrize("p", [0.1, 0.3, 0.7])
def test_dropout_rate_matches_p(p):
    m = _model(dropout=p)
    d = [m.decide(i, j, e).outcome == "drop" for (i, j) in LINKS for e in range(2000)]
    rate = np.mean(d)
    sigma = np.sqrt(p * (1 - p) / len(d))
    assert abs(rate - p) < 5 * sigma


def test_per_link_dropout_override():
    m = _model(dropout={"p": 0.0, "links": {"0->1": 1.0, "2->3": 0.5}})
    assert all(m.decide(0, 1, e).outcome == "drop" for e in range(100))
    assert all(m.decide(1, 0, e).outcome == "deliver" for e in range(100))  # directed
    rate = np.mean([m.decide(2, 3, e).outcome == "drop" for e in range(2000)])
    assert 0.4 < rate < 0.6


def _runs(bits):
    runs, n = [], 0
    for b in bits:
        if b:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    if n:
        runs.append(n)
    return runs


def test_gilbert_elliott_losses_come_in_bursts():
    # bad state loses everything, good state nothing: stationary loss 0.05 / (0.05 + 0.2) = 0.2
    m = _model(burst={"p_gb": 0.05, "p_bg": 0.2, "loss_good": 0.0, "loss_bad": 1.0})
    lost = [[m.decide(i, j, e).outcome == "drop" for e in range(3000)] for (i, j) in LINKS]
    rate = np.mean(lost)
    assert 0.15 < rate < 0.25
    mean_run = np.mean([r for row in lost for r in _runs(row)])
    iid = _model(dropout=float(rate))
    iid_run = np.mean([r for (i, j) in LINKS
                       for r in _runs([iid.decide(i, j, e).outcome == "drop" for e in range(3000)])])
    assert mean_run > 3 and mean_run > 2.5 * iid_run  # theory: 1/p_bg = 5 vs 1/(1-rate) = 1.25
    # the chain's state at e is the same whether computed first at e or after earlier epochs
    fresh = _model(burst={"p_gb": 0.05, "p_bg": 0.2, "loss_good": 0.0, "loss_bad": 1.0})
    assert [fresh.ge_bad(0, 1, e) for e in (2999, 17, 0)] == [m.ge_bad(0, 1, e) for e in (2999, 17, 0)]


def test_partitions_only_in_their_epochs():
    m = _model(partitions=[{"groups": [[0, 1], [2, 3]], "epochs": [5, 9]}])
    for (i, j) in LINKS:
        cross = (i < 2) != (j < 2)
        for e in range(20):
            out = m.decide(i, j, e).outcome
            assert out == ("partition" if cross and 5 <= e <= 9 else "deliver")


def test_robot_outside_every_group_is_isolated():
    m = _model(partitions=[{"groups": [[0, 1, 2]], "epochs": [0, 0]}])
    assert m.decide(0, 2, 0).outcome == "deliver"
    assert m.decide(3, 0, 0).outcome == m.decide(0, 3, 0).outcome == "partition"


def test_blackout_is_symmetric_and_scheduled():
    m = _model(blackout={"1": 0.3, "2": [3, 4]})
    hits = 0
    for e in range(300):
        b1 = m.blacked_out(1, e)
        hits += b1
        for x in (0, 2, 3):
            assert (m.decide(1, x, e).outcome == "blackout") == (m.decide(x, 1, e).outcome == "blackout")
            assert (m.decide(1, x, e).outcome == "blackout") == (b1 or m.blacked_out(x, e))
        assert m.blacked_out(2, e) == (e in (3, 4))
    assert 60 < hits < 120


def test_final_surfacing_is_fault_free_by_default():
    cfg = dict(dropout=1.0, partitions=[{"groups": [[0], [1, 2, 3]], "epochs": [0, 99]}],
               blackout={"0": 1.0})
    m = _model(**cfg)
    assert all(m.decide(i, j, 10, final=True).outcome == "deliver" for (i, j) in LINKS)
    assert all(m.decide(i, j, 10).outcome != "deliver" for (i, j) in LINKS)
    faulty = _model(faulty_final=True, **cfg)
    assert all(faulty.decide(i, j, 10, final=True).outcome != "deliver" for (i, j) in LINKS)


def test_range_needs_positions_and_cuts_far_links():
    m = _model(range=5.0)
    pos = np.array([[0.0, 0.0], [3.0, 4.0], [6.0, 0.0], [100.0, 0.0]])
    assert m.decide(0, 1, 0, pos).outcome == "deliver"   # distance 5: within range
    assert m.decide(0, 2, 0, pos).outcome == "range"
    assert m.decide(3, 1, 0, pos).outcome == "range"
    with pytest.raises(ValueError):
        m.decide(0, 1, 0)


def test_delay_marks_late_with_k():
    m = _model(delay={"k": 1, "p": 0.5, "links": {"0->1": 3}})
    assert all(m.decide(0, 1, e) .outcome == "late" and m.decide(0, 1, e).delay == 3 for e in range(50))
    late = [m.decide(2, 3, e) for e in range(2000)]
    assert all(d.delay == (1 if d.outcome == "late" else 0) for d in late)
    assert 0.4 < np.mean([d.outcome == "late" for d in late]) < 0.6


def test_decide_argument_errors():
    m = _model()
    for args in [(0, 0, 1), (0, N, 1), (-1, 0, 1), (0, 1, -1), (0, 1, 1.0), (True, 1, 0)]:
        with pytest.raises(ValueError):
            m.decide(*args)


def test_outcomes_are_the_documented_vocabulary():
    m = _model(dropout=0.3, delay={"k": 1, "p": 0.3}, blackout={"0": 0.2}, range=10.0,
               partitions=[{"groups": [[0, 1], [2, 3]], "epochs": [1, 2]}])
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [20.0, 0.0], [21.0, 0.0]])
    seen = {m.decide(i, j, e, pos).outcome for (i, j) in LINKS for e in range(40)}
    assert seen == set(OUTCOMES)


# --------------------------------------------------------------------------- configuration

def test_example_file_parses_and_round_trips(tmp_path):
    p = tmp_path / "faults.toml"
    p.write_text(EXAMPLE_TOML)
    cfg = load_faults_toml(p)
    assert cfg.dropout == 0.1 and cfg.burst == Burst(0.1, 0.4, 0.0, 0.9)
    assert cfg.partitions == (Partition(((0, 1), (2, 3)), (2, 6)),)
    assert cfg.delay_links[(1, 3)] == Delay(1, 0.5) and cfg.delay_links[(0, 2)] == Delay(2, 1.0)
    assert cfg.crash == {1: 65} and cfg.restart == {1: 90} and cfg.blackout_at == {3: frozenset({4, 5})}
    assert faults_from_dict(cfg.to_dict()) == cfg
    FaultModel(cfg, 0, 4)


def test_supervision_entries_parse_round_trip_and_refuse_what_is_wrong(tmp_path):
    from comms.faults import SupervisionEvent, to_toml

    cfg = faults_from_dict(tomllib.loads(EXAMPLE_TOML))
    assert cfg.supervision == (SupervisionEvent("hang", 40, 3),) and cfg.supervision_of(3).t == 40
    fc = faults_from_dict({"supervision": [{"event": "kill", "robot": 0, "t": 3}, {"event": "interrupt", "t": 9}]})
    assert fc.interrupt_at == 9 and fc.supervision_of(1) is None
    p = tmp_path / "s.toml"
    p.write_text(to_toml(fc))
    assert load_faults_toml(p) == fc
    for bad, needle in [([{"event": "nap", "robot": 1, "t": 1}], "supervision[0].event"),
                        ([{"event": "hang", "t": 1}], "needs robot"),
                        ([{"event": "interrupt", "t": 1, "robot": 0}], "no robot"),
                        ([{"event": "hang", "robot": 1}], "needs t"),
                        ([{"event": "hang", "robot": 1, "t": -1}], "supervision[0].t"),
                        ([{"event": "interrupt", "t": 0}], "supervision[0].t"),  # a robot's may be at 0
                        ([{"event": "hang", "robot": 1, "t": 2}, {"event": "kill", "robot": 1, "t": 3}], "one"),
                        ({"event": "hang"}, "array of tables")]:
        with pytest.raises(FaultConfigError) as e:
            faults_from_dict({"supervision": bad})
        assert needle in str(e.value)
    with pytest.raises(FaultConfigError, match="one fate"):
        faults_from_dict({"crash": {"1": 5}, "supervision": [{"event": "hang", "robot": 1, "t": 2}]})
    with pytest.raises(FaultConfigError, match="supervision"):
        faults_from_dict({"supervision": [{"event": "hang", "robot": 7, "t": 2}]}).check_robots(4)


BAD = [
    ("dropout = 1.5", "dropout"),
    ("dropout = -0.1", "dropout"),
    ("dropout = nan", "dropout"),
    ("dropout = true", "dropout"),
    ("dropout = 'x'", "dropout"),
    ("[dropout]\nlinks = {'0->0' = 0.5}", "0->0"),
    ("[dropout]\nlinks = {'0-1' = 0.5}", "0-1"),
    ("[dropout]\nlinks = {'0->1' = 2}", "0->1"),
    ("[dropout]\nq = 0.1", "dropout.q"),
    ("dropuot = 0.1", "dropuot"),
    ("[burst]\np_gb = 0.1", "burst"),
    ("[burst]\np_gb = 0.1\np_bg = 1.1", "burst.p_bg"),
    ("[blackout]\nx = 0.1", "blackout"),
    ("[blackout]\n'1' = [-1]", "blackout"),
    ("[blackout]\n'1' = 2.0", "blackout"),
    ("[[partitions]]\ngroups = [[0, 1], [1, 2]]\nepochs = [0, 1]", "partitions[0].groups"),
    ("[[partitions]]\ngroups = [[0, 1]]\nepochs = [3, 1]", "partitions[0].epochs"),
    ("[[partitions]]\ngroups = [[0, 1]]\nepochs = [-1, 1]", "partitions[0].epochs"),
    ("[[partitions]]\ngroups = [[0, 1]]", "partitions[0]"),
    ("partitions = 3", "partitions"),
    ("[delay]\nk = 0", "delay.k"),
    ("[delay]\np = 0.5", "delay"),
    ("[delay]\nlinks = {'0->1' = {p = 0.5}}", "delay.links"),
    ("range = 0", "range"),
    ("range = -3.0", "range"),
    ("[crash]\n'1' = 0", "crash"),
    ("[restart]\n'1' = 10", "restart"),
    ("[crash]\n'1' = 20\n[restart]\n'1' = 10", "restart"),
    ("faulty_final = 1", "faulty_final"),
    ("dropout = ", "invalid TOML"),
    ("[a\nb = 1", "invalid TOML"),
]


@pytest.mark.parametrize("text,names", BAD, ids=[b[0] for b in BAD])
def test_bad_faults_files_give_one_line_errors(tmp_path, text, names):
    p = tmp_path / "f.toml"
    p.write_text(text)
    with pytest.raises(FaultConfigError) as e:
        load_faults_toml(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg and names in msg, msg


def test_unreadable_faults_file(tmp_path):
    with pytest.raises(FaultConfigError) as e:
        load_faults_toml(tmp_path / "missing.toml")
    assert "\n" not in str(e.value) and "missing.toml" in str(e.value)
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(FaultConfigError):
        load_faults_toml(p)


def test_ids_are_checked_against_the_mission():
    for cfg in [{"dropout": {"links": {"0->4": 0.1}}}, {"blackout": {"4": 0.1}}, {"crash": {"7": 3}},
                {"partitions": [{"groups": [[0], [4]], "epochs": [0, 1]}]}, {"delay": {"links": {"5->1": 1}}}]:
        c = faults_from_dict(cfg)
        FaultModel(c, 0, 8)
        with pytest.raises(FaultConfigError):
            FaultModel(c, 0, 4)


def test_hand_built_configs_are_validated():
    with pytest.raises(FaultConfigError):
        FaultModel(FaultConfig(dropout=2.0), 0, N)
    with pytest.raises(FaultConfigError):
        FaultModel(FaultConfig(dropout_links={(1, 1): 0.5}), 0, N)
    with pytest.raises(ValueError):
        FaultModel(FaultConfig(), -1, N)


def test_cli_values_override_the_file():
    base = faults_from_dict(tomllib.loads(EXAMPLE_TOML))
    c = with_cli(base, dropout=0.5, range=3.0, crash=["2@40"], faulty_final=True)
    assert c.dropout == 0.5 and c.range == 3.0 and c.crash == {1: 65, 2: 40} and c.faulty_final
    assert c.burst == base.burst
    c = with_cli(None, crash=["1@10"], restart=["1@20"])
    assert c.crash == {1: 10} and c.restart == {1: 20} and not c.active
    for kw, flag in [({"dropout": 1.2}, "--dropout"), ({"range": 0.0}, "--range"),
                     ({"crash": ["x@3"]}, "--crash"), ({"crash": ["1@0"]}, "--crash"),
                     ({"restart": ["1"]}, "--restart"), ({"restart": ["1@5"]}, "restart")]:
        with pytest.raises(FaultConfigError) as e:
            with_cli(None, **kw)
        assert flag in str(e.value) and "\n" not in str(e.value)
    assert parse_id_at("3@17", "--crash") == (3, 17)


toml_scalar = st.one_of(st.booleans(), st.integers(-3, 12), st.floats(-1, 2), st.text(max_size=4),
                        st.lists(st.integers(-1, 6), max_size=3))
toml_keys = st.sampled_from(["dropout", "burst", "blackout", "partitions", "delay", "range", "crash",
                             "restart", "faulty_final", "p", "links", "k", "groups", "epochs", "p_gb",
                             "p_bg", "0", "1", "0->1", "1->1", "x"])
toml_value = st.recursive(toml_scalar, lambda c: st.lists(c, max_size=3)
                          | st.dictionaries(toml_keys, c, max_size=4), max_leaves=10)


@given(st.dictionaries(toml_keys, toml_value, max_size=5))
@settings(max_examples=200, deadline=None)
def test_loader_only_ever_raises_fault_config_error(d):
    try:
        cfg = faults_from_dict(d)
    except FaultConfigError as e:
        assert "\n" not in str(e)
        return
    assert faults_from_dict(cfg.to_dict()) == cfg
    try:
        m = FaultModel(cfg, 1, 8)
    except FaultConfigError:
        return
    pos = np.zeros((8, 2))
    assert all(m.decide(i, j, e, pos).outcome in OUTCOMES for i in range(3) for j in range(3) if i != j
               for e in range(3))
