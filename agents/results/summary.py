"""summary.json of a fleet mission, from the robots' final reports and logs (both worlds).

The mission's science is computed from the survivors' dataset: every survivor holds the same one
after the final surfacing and the reconciliation that follows it (`agreement` says whether they
do, and what each lacks; `dataset.agree` is its `agree`); where they differ (a mission stopped by
a signal between surfacings, a peer cut off past the reconciliation's deadline) the union of what
they hold is used, so no sample a survivor holds is missing from the science, and the mission
exits 1 (agents/mission/supervisor.py `mission_outcome`). From it: the final estimate after one full
hyperparameter fit, the metrics, the detect times and the pooled curves
(agents/results/outcome.py). The comms block sums the survivors' counters and, for incarnations
that died, their counters at their last surfacing, read from their own logs.

Supervision (agents/mission/runner.py): `complete` (false when a signal stopped the
mission), `stopped_by` ({signal, t, cut_short} or null), `degraded` (something unplanned was
lost), `lost` (who, reason, mission time, detail: robots and the recorder), and per robot
`last_t` (its last mission time) and, for a robot lost without a planned crash, `lost_at`,
`lost_reason` (one of LOSS_REASONS) and `lost_detail`. A survivor is a robot that reported and
was not lost; a robot that stopped early on its own is lost ("stopped") and not a survivor.
"""

from __future__ import annotations

import json

import numpy as np

from agents.gp.hyper import Hyper
from agents.results.outcome import empty_comms, held_times, mission_science, pooled_curve, truth_at
from comms.holdings import runs
from field.metrics import detect_times

#: detection radii (degrees) of the sensitivity study: summary.json's `detect_times_at`
DETECT_RADII = (0.5, 1.0, 2.0)
from field import samples


#: why a robot (or the recorder) was lost: its process ended without reporting ("died": exit code
#: or signal), it made no progress or its liveliness lapsed while its process ran and it was
#: killed ("hung"), its liveliness went and never came back (a robot on another host:
#: "unreachable"), it stopped early on a signal the runner did not send ("stopped")
LOSS_REASONS = ("died", "hung", "unreachable", "stopped")


def _supervision_keys(summary: dict, sup: dict | None) -> None:
    sup = sup or {}
    lost = []
    for rid, x in sorted((sup.get("lost") or {}).items()):
        lost.append({"who": f"robot {rid}", "id": rid, "reason": x["reason"], "at": x["at"], "detail": x["detail"]})
    if sup.get("recorder_lost"):
        x = sup["recorder_lost"]
        lost.append({"who": "the recorder", "id": None, "reason": x["reason"], "at": x["at"], "detail": x["detail"]})
    summary["complete"] = not sup.get("stopped_by")
    summary["stopped_by"] = sup.get("stopped_by")
    summary["degraded"] = bool(lost)
    summary["lost"] = lost
    if sup.get("deadlines"):
        summary["deadlines"] = sup["deadlines"]


def _robot_supervision(entry: dict, rid: int, sup: dict | None, rep: dict | None = None) -> None:
    sup = sup or {}
    if rep is not None:
        entry["last_t"] = rep["final_t"]
    if rid in (sup.get("last_t") or {}):
        entry["last_t"] = sup["last_t"][rid]
    if (sup.get("started") or {}).get(rid):  # its (last) process: forked by the launcher, exec'd, external
        entry["started"] = sup["started"][rid]
    x = (sup.get("lost") or {}).get(rid)
    if x is not None:
        entry["alive"] = False
        entry["lost_at"], entry["lost_reason"], entry["lost_detail"] = x["at"], x["reason"], x["detail"]


def union_rows(reports: list[dict]) -> list:
    """Every sample any of the reports holds, once, sorted by identity (origin, seq)."""
    rows = {}
    for rep in reports:
        for r in rep["samples"]:
            rows.setdefault((int(r[0]), int(r[1])), r)
    return [rows[k] for k in sorted(rows)]


def mission_averages(curves: dict) -> dict:
    """Every metric's mission average NAME@1-T: its curve averaged over t = 1..T (the basis of
    the paper's Tables I, II and VI)."""
    out = {}
    for k, c in curves.items():
        if c:
            out[f"{k}@1-{len(c)}"] = float(np.mean(c))
    return out
def agreement(survivors: dict[int, dict]) -> dict:
    """summary.json `agreement` (BRIEF): do the survivors (robots that reported and were not
    lost) hold one dataset? `digests` {id: dataset digest}; `lacking` {id: how many of the
    samples some survivor took (its own, origin = that survivor) it does not hold}; `agree`:
    at most one digest, so nobody lacks anything (a dataset holds its own robot's samples, and
    what the dead had shared, identically everywhere); with no survivor nothing differs, and the
    losses say what happened."""
    taken = set()
    for rid, rep in survivors.items():
        taken |= {(int(o), int(q)) for o, q, *_ in rep["samples"] if int(o) == rid}
    held = {rid: {(int(o), int(q)) for o, q, *_ in rep["samples"]} for rid, rep in survivors.items()}
    digests = {rid: rep["dataset_digest"] for rid, rep in sorted(survivors.items())}
    return {"agree": len(set(digests.values())) <= 1,  # no survivor: nothing differs (the loss says the rest)
            "digests": {str(r): d for r, d in digests.items()},
            "lacking": {str(r): len(taken - held[r]) for r in sorted(survivors)}}


def disagreement_line(a: dict) -> str:
    """One line saying how the survivors' datasets differ ('' if they agree)."""
    if a is None or a.get("agree", True):
        return ""
    lacking = [f"robot {r} lacks {n}" for r, n in a["lacking"].items() if n]
    groups: dict[str, list] = {}
    for r, d in a["digests"].items():
        groups.setdefault(d, []).append(r)
    digests = ", ".join(f"{d[:8]} (robot{'s' if len(rs) > 1 else ''} {', '.join(rs)})" for d, rs in groups.items())
    what = ("; ".join(lacking) + " of the samples the survivors took" if lacking else
            "they hold the same survivors' samples but differ in what the lost robots had shared")
    return f"the survivors' datasets differ: {what}; digests {digests}"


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
        "curves_basis": res.get("curves_basis"),
        "paths": res.get("paths"),
    }


def _outcome_and_curves(cfg, field, rows, tv, last, used, noise_std, held=None) -> dict:
    """The final fit and estimate, and the metric curves, at once on two threads: they are
    independent (the curves use the hyperparameters the robots used, not the final fit), each is
    the same sequence of single-threaded BLAS/LAPACK calls as when run alone (numpy releases the
    GIL in them), so the results are the same bits, and at n = N x budget samples each costs
    seconds (docs/notes/fleet-speed-and-scale.md). The field's lazily filled caches (extrema,
    hotspots, truth, grid) are filled first, here, so that the threads only read them."""
    from concurrent.futures import ThreadPoolExecutor

    field.argmax, field.f_max, field.f_min, field.hotspots(4)  # noqa: B018 - fills the caches
    field.truth(cfg.grid_n), field.grid(cfg.grid_n)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="curves") as pool:
        fut = pool.submit(pooled_curve, field, rows, tv, used, cfg.n_steps, cfg.grid_n, held)
        res = mission_science(field, rows, tv, last, noise_std, cfg.grid_n, cfg.detect_radius)
        res["curves"] = fut.result()
    return res


def fleet_summary(cfg, field, setups, reports: dict[int, dict], pids: dict[int, int | None],
                  crash: dict[int, int], restarted: dict[int, int], old_pids: dict[int, list[int]],
                  log_states, rec_info: dict, curves: bool = True, supervision: dict | None = None,
                  own_curves: dict | None = None) -> dict:
    """reports: rid -> report body (the survivors', and those of robots lost after reporting);
    pids: rid -> the process id of its last incarnation (None if never started); crash:
    scheduled crash times; restarted: rid -> restart time of robots that came back;
    log_states(rid) -> [{'inc', 'seqs', 'exchange', 'hypers'}] per incarnation log of robot rid
    (agents/mission/robot_node.log_state); rec_info: the recorder's counts; supervision: what
    the runner's supervisor saw (see the module docstring; None: a mission that ran as
    configured, in process); own_curves: a lone robot's curves read off its own GP at every step
    (agents/mission/inprocess.py `OwnCurve`), which are the pooled curves of its dataset, used
    instead of rebuilding them when that robot is the only survivor and its dataset is its
    steps."""
    lost = (supervision or {}).get("lost") or {}
    alive = sorted(r for r in reports if r not in lost)
    digests = {reports[r]["dataset_digest"] for r in alive}
    if len(digests) == 1:
        rows = samples.as_rows(reports[alive[0]]["samples"])
    else:  # none, or survivors that differ (stopped between surfacings): the union of what they hold
        rows = samples.as_rows(union_rows([reports[r] for r in alive]))
    setup0 = setups[0]
    if alive:
        tv = truth_at(field, rows[:, samples.XY])
        # no oracle: the final fit starts from what the lowest-id survivor used last, the curves
        # use what it used at each t (its logs say; a TrueGP robot's never change)
        last = Hyper.from_dict(reports[alive[0]]["hyper"])
        if not curves:
            res = mission_science(field, rows, tv, last, setup0.noise_std, cfg.grid_n, cfg.detect_radius)
        else:
            used = last
            states = log_states(alive[0]) if (cfg.gp != "true" or cfg.robots > 1) else []
            if cfg.gp != "true":
                steps: dict = {}
                for st in states:
                    steps.update(st["hypers"])
                used = {t: Hyper.from_dict(h) for t, h in steps.items()} or last
            held = None
            if cfg.robots > 1:  # the combined GP as the lowest-id survivor held it (outcome.py)
                held = held_times(rows, cfg.n_steps, cfg.epoch_steps,
                                  [s for st in states for s in st.get("surfaces", [])] if cfg.faults else None)
            if own_curves is not None and held is None and alive == [0] and len(rows) == cfg.n_steps:
                res = mission_science(field, rows, tv, last, setup0.noise_std, cfg.grid_n, cfg.detect_radius)
                res["curves"] = own_curves
            else:
                res = _outcome_and_curves(cfg, field, rows, tv, last, used, setup0.noise_std, held)
            res["curves_basis"] = (f"combined GP held by robot {alive[0]} after each surfacing" if held is not None
                                   else "the robot's own GP at each mission time")
            res["metrics"].update(mission_averages(res["curves"]))
    else:
        res = {"hotspot": None, "true_hotspot": [float(v) for v in field.argmax], "metrics": None,
               "detect_times": None, "final_fit": None}
    robots = []
    by_origin = {rid: int(np.sum(rows[:, samples.ORIGIN] == rid)) for rid in range(cfg.robots)}
    dead_incs = {}  # rid -> log states of incarnations that never reported
    for rid in range(cfg.robots):
        rep = reports.get(rid) if rid in alive else None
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
        _robot_supervision(entry, rid, supervision, rep)
        if rid in lost and rid not in crash:
            dead_incs[rid] = [st for st in log_states(rid) if not (rep and st["inc"] == rep.get("inc", 0))]
        robots.append(entry)
    if cfg.fault_config.bandwidth is not None:
        _undelivered(robots, {r: reports[r] for r in alive})
    comms = empty_comms()
    for rep in (reports[r] for r in alive):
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
    # the same samples, other detection radii (the detection rule's sensitivity)
    if res["detect_times"] is not None:
        summary["detect_times_at"] = {f"{r:g}": [None if v is None else int(v) for v in detect_times(
            field, rows[:, samples.XY], rows[:, samples.T].astype(int), radius=r, k=len(res["detect_times"]))]
            for r in DETECT_RADII}
    summary["dataset"] = {"size": int(len(rows)), "agree": len(digests) == 1,
                          "by_origin": {str(k): v for k, v in by_origin.items()}}
    summary["agreement"] = agreement({r: reports[r] for r in alive})
    _supervision_keys(summary, supervision)
    return summary


def undelivered(held: set, union: set) -> dict[str, list[list[int]]]:
    """What a robot lacks of `union` (sample identities (origin, seq) some survivor holds), as
    {origin: [[first seq, last seq], ...]} runs (empty: it holds every sample)."""
    lacking: dict[int, list[int]] = {}
    for o, s in union - held:
        lacking.setdefault(o, []).append(s)
    return {str(o): [list(r) for r in runs(lacking[o])] for o in sorted(lacking)}


def _undelivered(robots: list[dict], reports: dict[int, dict]) -> None:
    """robots[].undelivered under a byte budget: the samples a survivor took that never reached it."""
    held = {r: {(int(row[0]), int(row[1])) for row in rep["samples"]} for r, rep in reports.items()}
    union = set().union(*held.values()) if held else set()
    for entry in robots:
        if entry["id"] in held:
            entry["undelivered"] = undelivered(held[entry["id"]], union)


def stopped_summary(cfg, field, reports: dict[int, dict], pids: dict[int, int | None], rec_info: dict,
                    supervision: dict) -> dict:
    """summary.json of a mission cut short by a second signal: who was where, no science (the
    final fit is the runner's own work, which the second signal stops)."""
    lost = supervision.get("lost") or {}
    robots = []
    for rid in range(cfg.robots):
        rep = reports.get(rid)
        entry = {"id": rid, "pid": rep["pid"] if rep else pids.get(rid), "alive": rep is not None and rid not in lost,
                 "samples_taken": rep["samples_taken"] if rep else None,
                 "dataset_size": rep["dataset_size"] if rep else None,
                 "dataset_digest": rep["dataset_digest"] if rep else None,
                 "hotspot": rep["hotspot"] if rep else None}
        _robot_supervision(entry, rid, supervision)
        robots.append(entry)
    comms = empty_comms()
    comms["recorder"] = rec_info
    res = {"hotspot": None, "true_hotspot": [float(v) for v in field.argmax], "metrics": None, "detect_times": None}
    summary = summary_doc(cfg, res, robots, comms)
    summary["dataset"] = None
    _supervision_keys(summary, supervision)
    return summary
