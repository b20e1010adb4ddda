"""docs/configuration.md: every configuration key (config.json, `--config`, the Python API) and
every faults-file key, with type, units, default and meaning, generated from the code.

Types and defaults come from `MissionConfig` and the `hotspot run` parser; the meaning and units
are written here, one line per key. tests/test_config_reference.py fails when a configuration
field or a top-level faults key has no line here, when a documented faults key is not accepted
by `comms.faults.faults_from_dict`, and when docs/configuration.md is not what this makes:

    python -m agents.cli.reference > docs/configuration.md
"""

from __future__ import annotations

import dataclasses
import json
import sys
import typing

from agents.plan.config import CONFIG_FORMAT, MissionConfig

#: key: (units, meaning)
MISSION = {
    "mission": ("", "mission name: the key space hotspot/<mission>/; empty: a fresh unique name"),
    "robots": ("", "number of robots, ids 0..N-1 (1: Table I's single robot)"),
    "field": ("", "field spec: synthetic, chlorophyll:PATH, chlorophyll:builtin[-YYYY-MM], grid:PATH.npz, gp:SEED, bumps:SEED"),
    "planner": ("", "mcts (GP-UCB Monte Carlo tree search) or bst (boustrophedon)"),
    "gp": ("", "hyperparameters: true (known), adapt (scheduled), opt (optimised every step)"),
    "partition": ("", "voronoi (each robot plans in its own cell) or none"),
    "generators": ("", "Voronoi generators: positions, centroids (one weighted-centroid step) or lloyd"),
    "budget": ("mission time (steps of length step + eta)", "time budget; null: 350 for one robot, 130 for a fleet"),
    "epoch_steps": ("steps", "steps between surfacings"),
    "seed": ("", "random seed of the mission (science and faults)"),
    "noise_pct": ("% of the field's range", "sensor noise standard deviation"),
    "step": ("degrees", "step length (unit speed)"),
    "eta": ("mission time", "measurement time per step"),
    "iterations": ("", "MCTS build iterations per plan"),
    "delta": ("", "GP-UCB confidence parameter delta in beta_t"),
    "grid_n": ("points per axis", "prediction grid (the paper's 130 x 130)"),
    "starts": ("degrees [lon, lat]", "start positions, one per robot; null: the paper's"),
    "bst_angle": ("radians", "fix the boustrophedon's orientation; null: derived"),
    "detect_radius": ("degrees", "hotspot detection radius; null: 1 (one step)"),
    "barrier_timeout": ("seconds (wall clock)", "how long a robot waits for a live peer at a barrier round"),
    "start_timeout": ("seconds (wall clock)", "how long the fleet may take to come up; null: derived"),
    "faults": ("", "the faults file as a table (the keys below); {} for none"),
    "record": ("", "start the mission recorder (mission.mcap)"),
    "resend_all": ("", "traffic baseline: every robot resends all its samples at every surfacing"),
    "mcts_kernel": ("", "MCTS search loop: auto, numba or numpy (the same plans)"),
    "rollout_horizon": ("", "GP-MCTS rollouts last the mission's remaining budget (mission) or the epoch's remaining "
                            "steps (epoch), minus the node's depth; null: mission for one robot, epoch for a fleet "
                            "(docs/science.md)"),
    "rollout_boundary": ("", "a rollout step that would leave the robot's region is redrawn (redraw) or ends the "
                             "rollout (stop); null: stop for one robot, redraw for a fleet (docs/science.md)"),
    "kernel": ("", "the GP's kernel for TrueGP, AdaptGP and OptGP: se (the paper's), matern32 or matern52 "
                   "(product Matern, docs/science.md)"),
    "compression": ("", "chunk compression of every recording: zstd, lz4 or none"),
    "wire": ("", "envelope format of data, ack, repair, report and sync: binary (about 27 bytes a sample) or json "
                 "(docs/messages.md)"),
    "send_order": ("", "which own samples a data message carries first when a byte budget cuts it: oldest, newest, "
                       "spread (farthest-point) or ucb (highest mu + beta^1/2 sigma first)"),
}

#: (key path, type, units, default, meaning, an example value the parser accepts)
FAULTS = [
    ("dropout", "float or table", "probability", "0", "each directed link loses a surfacing's exchange", 0.2),
    ("dropout.p", "float", "probability", "0", "the global dropout when given as a table", {"p": 0.2}),
    ("dropout.links", "table \"i->j\" = float", "probability", "{}", "per directed link overrides",
     {"p": 0.1, "links": {"0->1": 0.9}}),
    ("burst.p_gb", "float", "probability per surfacing", "required", "Gilbert-Elliott: good -> bad",
     {"p_gb": 0.1, "p_bg": 0.4}),
    ("burst.p_bg", "float", "probability per surfacing", "required", "Gilbert-Elliott: bad -> good",
     {"p_gb": 0.1, "p_bg": 0.4}),
    ("burst.loss_good", "float", "probability", "0", "loss in the good state",
     {"p_gb": 0.1, "p_bg": 0.4, "loss_good": 0.01}),
    ("burst.loss_bad", "float", "probability", "1", "loss in the bad state",
     {"p_gb": 0.1, "p_bg": 0.4, "loss_bad": 0.9}),
    ("blackout.\"ID\"", "float or list of int", "probability per surfacing, or surfacing indices", "none",
     "robot ID misses whole surfacings", {"2": 0.1, "3": [4, 5]}),
    ("partitions[].groups", "list of lists of robot ids", "", "required",
     "groups that cannot hear each other", [{"groups": [[0, 1], [2, 3]], "epochs": [2, 6]}]),
    ("partitions[].epochs", "[first, last]", "surfacing indices, inclusive", "required",
     "when the partition holds", [{"groups": [[0], [1]], "epochs": [1, 3]}]),
    ("delay.k", "int >= 1", "surfacings", "none", "an exchange arrives k surfacings late", {"k": 1}),
    ("delay.p", "float", "probability", "1", "how often (needs k)", {"k": 1, "p": 0.2}),
    ("delay.links", "table \"i->j\" = int or {k, p}", "surfacings, probability", "{}", "per directed link delays",
     {"links": {"0->2": 2, "1->3": {"k": 1, "p": 0.5}}}),
    ("range", "float > 0", "degrees", "none", "a link exists only between robots within this distance", 15.0),
    ("crash.\"ID\"", "int >= 1", "mission time", "none", "SIGKILL robot ID at this step", {"1": 65}),
    ("restart.\"ID\"", "int", "mission time", "none", "bring robot ID back (after its crash)", {"1": 90}),
    ("stall.\"ID\"", "list of int >= 1", "surfacing indices", "none",
     "robot ID reaches these surfacings after the others' round deadline", {"1": [3]}),
    ("faulty_final", "bool", "", "false", "let faults hit the final surfacing too", True),
    ("bandwidth.bytes", "int >= 1", "wire bytes per directed link per surfacing", "none (unlimited)",
     "a link's byte budget: each receiver keeps the longest prefix that fits, the rest waits", {"bytes": 340}),
    ("bandwidth.preset", "iridium-sbd or radio", "", "none",
     "a named budget: iridium-sbd = 270 bytes (the mobile-terminated hop), radio = 16384", {"preset": "iridium-sbd"}),
    ("bandwidth.links", "table \"i->j\" = int >= 1", "bytes per surfacing", "{}", "per directed link budgets",
     {"bytes": 340, "links": {"0->1": 1024}}),
    ("bandwidth.after", "bool", "", "false", "keep the budget for the reconciliation after the mission too",
     {"bytes": 340, "after": True}),
    ("supervision[].event", "hang, kill, freeze or interrupt", "", "required",
     "a supervision event: robot hangs (blocked), is SIGKILLed, is SIGSTOPped; or the mission is asked to stop",
     [{"event": "hang", "robot": 1, "t": 30}]),
    ("supervision[].t", "int >= 1", "mission time", "required", "when the event happens",
     [{"event": "interrupt", "t": 40}]),
    ("supervision[].robot", "int", "robot id", "required (none for interrupt)", "whom the event concerns",
     [{"event": "kill", "robot": 2, "t": 25}]),
]


def _type_name(tp) -> str:
    args = [a for a in typing.get_args(tp) if a is not type(None)] if typing.get_origin(tp) in (
        typing.Union, getattr(__import__("types"), "UnionType", None)) else None
    if args is not None:
        return " or ".join(_type_name(a) for a in args) + " or null"
    if isinstance(tp, type) and not typing.get_args(tp):
        return {"str": "string"}.get(tp.__name__, tp.__name__)
    return str(tp).replace("typing.", "").replace("dict[str, Any]", "table")


def _flags() -> dict[str, str]:
    """configuration key -> the `hotspot run` flag that sets it."""
    from agents.cli.main import build_parser

    run = next(a for a in build_parser()._subparsers._group_actions[0].choices.items() if a[0] == "run")[1]
    out = {}
    for act in run._actions:
        if act.option_strings and act.dest in MISSION:
            out[act.dest] = act.option_strings[0]
    out.setdefault("faults", "--faults FILE, --dropout, --crash, --restart, --faulty-final")
    out.setdefault("record", "--no-record")
    return out


def _default(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        return json.dumps(f.default)
    return json.dumps(f.default_factory())  # type: ignore[misc]


def fault_example(key: str) -> dict:
    """The faults dict documenting `key` (its example value, under the key's top level)."""
    path, *_, example = next(row for row in FAULTS if row[0] == key)
    top = path.split(".")[0].split("[")[0]
    if top in ("crash", "restart"):
        return {"crash": {"1": 65}, "restart": {"1": 90}} if top == "restart" else {top: example}
    return {top: example}


def markdown() -> str:
    hints = typing.get_type_hints(MissionConfig)
    flags = _flags()
    out = ["# Configuration reference", "",
           "Generated by `python -m agents.cli.reference > docs/configuration.md` from the code",
           "(agents/plan/config.py, comms/faults.py); tests/test_config_reference.py checks it.", "",
           "## The mission configuration", "",
           "`hotspot run` writes it as `config.json` in the output directory; `hotspot run --config FILE` and",
           "`agents.api.run_mission(**keys)` take the same keys (flags given beside `--config` win).",
           f"The file also carries `\"format\": {CONFIG_FORMAT}` (the layout of the file: a file without it is read as",
           "format 1; a newer format is refused with one line saying so). Unknown keys are refused.", "",
           "| key | flag | type | units | default | meaning |", "|---|---|---|---|---|---|"]
    for f in dataclasses.fields(MissionConfig):
        units, meaning = MISSION[f.name]
        tp, default = _type_name(hints[f.name]), _default(f)
        if f.name == "faults":  # a FaultConfig in the code; the file holds its table form (to_dict)
            tp, default = "table", json.dumps(MissionConfig().to_dict()["faults"])
        out.append(f"| `{f.name}` | `{flags.get(f.name, '-')}` | {tp} | {units or '-'} | "
                   f"`{default}` | {meaning} |")
    out += ["", "## The faults file (`--faults FILE.toml`, the configuration's `faults`)", "",
            "Every key is optional; unknown keys are refused with one line naming them. Robot ids are",
            "written as strings (`\"1\" = 65`), links as `\"i->j\"` (directed). Surfacing indices count from 1.",
            "What each fault does and in which order: [faults.md](faults.md).", "",
            "| key | type | units | default | meaning |", "|---|---|---|---|---|"]
    for path, tp, units, dflt, meaning, _ in FAULTS:
        out.append(f"| `{path}` | {tp} | {units or '-'} | {dflt} | {meaning} |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.stdout.write(markdown())
