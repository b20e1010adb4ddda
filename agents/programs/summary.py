"""summary.json of a fleet mission, from the robots' final reports and logs (both worlds).

The mission's science is computed from the lowest-id survivor's dataset (every survivor holds the
same one after the fault-free final surfacing; `dataset.agree` says whether they do): the final
estimate after one full hyperparameter fit, the metrics, the detect times and the pooled curves
(agents/programs/outcome.py). The comms block sums the survivors' counters and, for incarnations
that died, their counters at their last surfacing, read from their own logs.
"""

from __future__ import annotations

import json

import numpy as np

from agents.gp.hyper import Hyper
from agents.programs.outcome import empty_comms, mission_outcome, pooled_curve, truth_at
from field.metrics import detect_times

#: detection radii (degrees) of the sensitivity study: summary.json's `detect_times_at`
DETECT_RADII = (0.5, 1.0, 2.0)
from field import samples


def summary_doc(cfg, res: dict, robots: list, comms: dict) -> dict:
    """The summary.json document (BRIEF's contract keys first)."""
    return {
        "config": json.loads(cfg.to_json()),
        "mission": cfg.mission,
        "hotspot": res["hotspot"],
        "true_hotspot": res["true_hotspot"],
        "metrics": res["metrics"],
        "detect_times": res["detect_times"],
        "robots": robots,
        "comms": comms,
        "final_fit": res.get("final_fit"),
        "curves": res.get("curves"),
        "paths": res.get("paths"),
    }


def fleet_summary(cfg, field, setups, reports: dict[int, dict], pids: dict[int, int | None],
                  crash: dict[int, int], restarted: dict[int, int], old_pids: dict[int, list[int]],
                  log_states, rec_info: dict, curves: bool = True) -> dict:
    """reports: rid -> final report body (survivors only); pids: rid -> the process id of its
    last incarnation (None if never started); crash: scheduled crash times; restarted: rid ->
    restart time of robots that came back; log_states(rid) -> [{'inc', 'seqs', 'exchange'}] per
    incarnation log of robot rid (agents/programs/robot_node.log_state); rec_info: the
    recorder's counts."""
    alive = sorted(reports)
    if not alive:
        raise RuntimeError("no robot reported: every robot died")
    base = reports[alive[0]]
    rows = samples.as_rows(base["samples"])
    tv = truth_at(field, rows[:, samples.XY])
    # no oracle: the final fit starts from what that robot used last, the curves use what it
    # used at each t (its logs say; a TrueGP robot's never change)
    last = Hyper.from_dict(base["hyper"])
    res = mission_outcome(field, rows, tv, last, setups[0].noise_std, cfg.grid_n, cfg.detect_radius)
    if curves:
        used = last
        if cfg.gp != "true":
            steps: dict = {}
            for st in log_states(alive[0]):
                steps.update(st["hypers"])
            used = {t: Hyper.from_dict(h) for t, h in steps.items()} or last
        res["curves"] = pooled_curve(field, rows, tv, used, cfg.n_steps, cfg.grid_n)
    robots = []
    by_origin = {rid: int(np.sum(rows[:, samples.ORIGIN] == rid)) for rid in range(cfg.robots)}
    dead_incs = {}  # rid -> log states of incarnations that never reported
    for rid in range(cfg.robots):
        rep = reports.get(rid)
        if rep:
            entry = {"id": rid, "pid": rep["pid"], "alive": True, "samples_taken": rep["samples_taken"],
                     "dataset_size": rep["dataset_size"], "dataset_digest": rep["dataset_digest"],
                     "hotspot": rep["hotspot"], "timing": rep.get("timing"), "inc": rep.get("inc", 0),
                     "fits_not_converged": rep["fits_not_converged"]}
        else:
            entry = {"id": rid, "pid": pids.get(rid), "alive": False, "samples_taken": None,
                     "dataset_size": None, "dataset_digest": None, "hotspot": None}
        entry["samples_in_dataset"] = by_origin[rid]
        if rid in crash:
            entry["crashed_at"] = crash[rid]
            states = log_states(rid)
            entry["samples_logged"] = len(set().union(*(st["seqs"] for st in states))) if states else None
            dead_incs[rid] = [st for st in states if not (rep and st["inc"] == rep.get("inc", 0))]
        if rid in restarted:
            entry["restarted_at"] = restarted[rid]
            entry["previous_pids"] = old_pids.get(rid, [])
        robots.append(entry)
    comms = empty_comms()
    for rep in reports.values():
        c = rep["comms"]
        for k in ("messages_sent", "messages_received", "bytes_sent", "bytes_received", "barrier_timeouts"):
            comms[k] += c.get(k, 0)
        for k in ("event_messages", "event_bytes"):
            comms[k] = comms.get(k, 0) + c.get(k, 0)
        for reason, n in c.get("rejected", {}).items():
            comms["rejected"][reason] = comms["rejected"].get(reason, 0) + n
        for link, v in c.get("links", {}).items():
            comms["links"][link] = dict(v)
    # Incarnations that died count up to their last surfacing, from their own logs.
    for rid, states in dead_incs.items():
        for st in states:
            c = st["exchange"]
            for k in ("messages_sent", "messages_received", "bytes_sent", "bytes_received"):
                comms[k] += (c.get("comms") or {}).get(k, 0)
            comms["barrier_timeouts"] += c.get("barrier_timeouts", 0)
            for link, v in (c.get("links") or {}).items():
                cur = comms["links"].setdefault(link, dict.fromkeys(v, 0))
                for f, n in v.items():
                    cur[f] = cur.get(f, 0) + n
    comms["links"] = dict(sorted(comms["links"].items()))
    comms["recorder"] = rec_info
    paths = []
    for rid in range(cfg.robots):
        sel = rows[rows[:, samples.ORIGIN] == rid]
        sel = sel[np.argsort(sel[:, samples.SEQ])]
        paths.append([list(setups[rid].start)] + sel[:, samples.XY].tolist())
    res["paths"] = paths
    summary = summary_doc(cfg, res, robots, comms)
    # the same samples, other detection radii (the rule's sensitivity, issue 11)
    summary["detect_times_at"] = {f"{r:g}": [None if v is None else int(v) for v in detect_times(
        field, rows[:, samples.XY], rows[:, samples.T].astype(int), radius=r, k=len(res["detect_times"]))]
        for r in DETECT_RADII}
    digests = {r["dataset_digest"] for r in robots if r["alive"]}
    summary["dataset"] = {"size": int(len(rows)), "agree": len(digests) == 1,
                          "by_origin": {str(k): v for k, v in by_origin.items()}}
    return summary
