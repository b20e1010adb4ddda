"""`hotspot experiment NAME`: the paper's tables over many seeded trials, beside its numbers.

A trial is one mission; trial i has seed `--seed` + i, and with `--fields FAMILY:A-B` it runs on
field FAMILY:(A + i) (B - A + 1 trials). Every method runs on the same trials (paired). Single-
robot tables (I-III) run the robot in process; fleet tables (IV-VI, the partition and fault
studies) run real robot processes over Zenoh unless `--in-process` (the same robots, protocol and
faults over the in-memory network: the same numbers). Trials run here (`--jobs` at a time in
process) or on a Dask cluster (`--scheduler`, agents/experiments/cluster.py); each one is stored as
it finishes (agents/experiments/trials.py), so `--resume` runs only what is missing, and one that
fails is recorded (`failures`) while the others go on (exit 1 after writing).

The experiment JSON (BRIEF's contract): experiment, trials, seeds, fields (each trial's field
spec and digest), results {METHOD: {METRIC: {mean, std, n[, n_censored]}}}, paired
{"A vs B": {METRIC: {mean_diff, ci95, wilcoxon_p, n}}} (agents/experiments/stats.py), paper,
failures [{method, seed, error}], provenance {versions, numerics} (logs/provenance.py: the
package versions and the BLAS library and kernel, numpy SIMD levels and processor of the process
that ran the trials; docs/fields.md says which results are bit-identical only on the same kernel).
Timings (wall_s) stay apart from the science.
"""

from __future__ import annotations

import itertools
import json
import re
import sys
import time
from pathlib import Path

import numpy as np

from agents.plan.config import ROLLOUT_BOUNDARIES, ROLLOUT_HORIZONS, ConfigError, MissionConfig
from agents.plan.options import ExperimentOptions
from agents.results.outcome import METRIC_KEYS
from agents.experiments.paper import PAPER, basis
from agents.experiments.stats import FEW_TRIALS, aggregate, mean_std_cell, paired
from agents.experiments.trials import TrialStore, carry_kernel, config_hash, make_task, trial_key

WINDOWS = ((1, 100), (101, 200), (201, 350))
#: single-robot metrics also reported at these mission times (NAME@t)
POINTS = (100, 200, 350)
#: the real chlorophyll every chlorophyll table runs on unless --field says otherwise
BUILTIN_CHLOROPHYLL = "chlorophyll:builtin"
_FAMILY = re.compile(r"^(gp|bumps):(\d+)-(\d+)((?:,[a-z_]+=[^,]+)*)$")


def log(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


# ---------------------------------------------------------------------- the experiments
def _methods(name: str, a: ExperimentOptions) -> tuple[dict[str, dict], int, bool]:
    """{METHOD: config overrides}, default trials, whether trials need robot processes."""
    fld = a.field
    if name == "table1":
        base = _rollout_options({"robots": 1, "field": fld or "synthetic", "budget": a.budget or 350}, a)
        return {"BST": dict(base, planner="bst"), "TrueGP-MCTS": dict(base, planner="mcts")}, 10, False
    if name == "table2":
        base = _rollout_options({"robots": 1, "field": fld or BUILTIN_CHLOROPHYLL, "budget": a.budget or 350}, a)
        return {"BST": dict(base, planner="bst"), "TrueGP-MCTS": dict(base, planner="mcts")}, 10, False
    if name == "table3":
        base = _rollout_options({"robots": 1, "field": fld or "synthetic", "budget": a.budget or 350,
                                 "planner": "mcts"}, a)
        return {"AdaptGP-MCTS": dict(base, gp="adapt"), "OptGP-MCTS": dict(base, gp="opt"),
                "TrueGP-MCTS": dict(base, gp="true")}, 20, False
    if name in ("table4", "table5"):
        base = {"robots": 4 if name == "table4" else 3, "field": fld or "synthetic", "budget": a.budget or 130}
        _fleet_options(base, a)
        return {"No Partition": dict(base, partition="none"), "Voronoi": dict(base, partition="voronoi")}, 15, True
    if name == "table6":
        base = {"robots": 4, "field": fld or BUILTIN_CHLOROPHYLL, "budget": a.budget or 130}
        _fleet_options(base, a)
        return {"BST": dict(base, planner="bst"), "No Partition": dict(base, partition="none"),
                "Voronoi": dict(base, partition="voronoi")}, 10, True
    if name == "rollouts":
        base = {"robots": 4, "field": fld or "synthetic", "budget": a.budget or 130}
        _fleet_options(base, a, rollout=False)
        out = {}
        for part, label in (("none", "No Partition"), ("voronoi", "Voronoi")):
            for h, b in ROLLOUT_READINGS:
                out[f"{label} ({h}, {b})"] = dict(base, partition=part, rollout_horizon=h, rollout_boundary=b)
        return out, 15, True
    if name == "partitions":
        base = {"robots": 4, "field": fld or "synthetic", "budget": a.budget or 130, "partition": "voronoi"}
        _fleet_options(base, a)
        return {"No Partition": dict(base, partition="none"),
                "Voronoi (positions)": dict(base, generators="positions"),
                "Voronoi (centroids)": dict(base, generators="centroids"),
                "Voronoi (lloyd)": dict(base, generators="lloyd")}, 15, True
    if name == "faults":
        base = {"robots": 4, "field": fld or "synthetic", "budget": a.budget or 130, "partition": "voronoi"}
        _fleet_options(base, a)
        n_epochs = -(-base["budget"] // base.get("epoch_steps", MissionConfig.epoch_steps))
        mid = (n_epochs // 4, n_epochs // 4 + n_epochs // 2 - 1)  # the middle half of the surfacings
        conds = {f"dropout {p:g}": {"dropout": p} for p in (0.0, 0.1, 0.3, 0.5, 0.7, 0.9)}
        conds["burst"] = {"burst": {"p_gb": 0.2, "p_bg": 0.4, "loss_good": 0.0, "loss_bad": 0.9}}
        conds["partition 2+2"] = {"partitions": [{"groups": [[0, 1], [2, 3]], "epochs": list(mid)}]}
        conds["blackout"] = {"blackout": {"1": list(range(mid[0], mid[1] + 1))}}
        conds["crash at half time"] = {"crash": {"1": base["budget"] // 2}}
        return {k: dict(base, faults=v) for k, v in conds.items()}, 10, True
    if name == "bandwidth":  # agents/experiments/bandwidth_study.py
        from agents.experiments import bandwidth_study

        base = {"robots": 4, "field": fld or "synthetic", "budget": a.budget or 130, "partition": "voronoi"}
        if a.epoch_steps:
            base["epoch_steps"] = a.epoch_steps
        return bandwidth_study.methods(base), 10, True
    raise ConfigError(f"unknown experiment {name!r}: table1, table2, table3, table4, table5, table6, rollouts, "
                      f"partitions, faults, bandwidth")


#: the fault study's reference condition (its Holm family: every other condition against it)
NO_FAULT = "dropout 0"
#: the four readings of "the remaining time budget minus the node's depth" (horizon, boundary)
ROLLOUT_READINGS = tuple((h, b) for h in ROLLOUT_HORIZONS for b in ROLLOUT_BOUNDARIES)


def _rollout_options(base: dict, a: ExperimentOptions) -> dict:
    """--rollout-horizon / --rollout-boundary into a table's configuration (only when given, so
    that a table's configuration, and its trials' hash, stays what it was without them)."""
    if a.rollout_horizon:
        base["rollout_horizon"] = a.rollout_horizon
    if a.rollout_boundary:
        base["rollout_boundary"] = a.rollout_boundary
    return base


def _fleet_options(base: dict, a: ExperimentOptions, rollout: bool = True) -> dict:
    """A fleet table's --epoch-steps and rollout flags, where given."""
    if a.epoch_steps:
        base["epoch_steps"] = a.epoch_steps
    if rollout:
        _rollout_options(base, a)
    elif a.rollout_horizon or a.rollout_boundary:
        raise ConfigError("the rollouts experiment runs every rollout reading: drop --rollout-horizon/--rollout-boundary")
    return base


def kernel_list(text: str | None) -> list[str]:
    """`--kernel K` or `--kernel K1,K2,...` (the kernel study); [] for the configuration's."""
    from agents.plan.config import KERNELS

    ks = [k.strip() for k in (text or "").split(",") if k.strip()]
    bad = [k for k in ks if k not in KERNELS]
    if bad or len(set(ks)) != len(ks):
        raise ConfigError(f"--kernel expects one of {', '.join(KERNELS)} or a comma-separated list of distinct ones, "
                          f"got {text!r}")
    return ks


def kernel_pairs(methods) -> list[tuple[str, str]] | None:
    """The kernel study's family (methods named "METHOD (KERNEL)"): per method, each other
    kernel against the first one given (the paper's SE when listed first). None: not a kernel
    study."""
    from agents.plan.config import KERNELS

    split = [m.rpartition(" (") for m in methods]
    if not split or not all(sep and k.endswith(")") and k[:-1] in KERNELS for _, sep, k in split):
        return None
    first: dict[str, str] = {}
    out = []
    for m, (base, _, k) in zip(methods, split):
        if base not in first:
            first[base] = m
        else:
            out.append((m, first[base]))
    return out


def paper_for(name: str, methods) -> dict:
    """The paper's numbers for the table's methods; in the kernel study beside the SE rows only
    (the paper's GP is SE)."""
    table = PAPER.get(name, {})
    if kernel_pairs(list(methods)) is None:
        return table
    out = {}
    for m in methods:
        base, _, k = m.rpartition(" (")
        if k == "se)" and base in table:
            out[m] = table[base]
    return out


def pairs_of(name: str, methods) -> list[tuple[str, str]] | None:
    """The method pairs an experiment compares (None: every pair). The rollout study compares,
    per reading, Voronoi with No Partition, and per partition each reading with the current
    default (mission, redraw); the fault study each condition with the fault-free fleet
    (`NO_FAULT`: 9 pairs, so that 10 trials can show a win: 9 x 2/1024 < 0.05, where all 45
    pairs could not); the kernel study (`--kernel se,matern32,...`) each method under
    each other kernel with the same method under the first: the family a Holm correction runs
    over."""
    kp = kernel_pairs(list(methods))
    if kp is not None:
        return kp
    if name == "faults":  # each fault condition against the fault-free fleet: the study's question
        ms = list(methods)
        return [(m, NO_FAULT) for m in ms if m != NO_FAULT] if NO_FAULT in ms else None
    if name != "rollouts":
        return None
    ms = list(methods)
    out = []
    for h, b in ROLLOUT_READINGS:
        a_, b_ = f"Voronoi ({h}, {b})", f"No Partition ({h}, {b})"
        if a_ in ms and b_ in ms:
            out.append((a_, b_))
    for label in ("Voronoi", "No Partition"):
        ref = f"{label} (mission, redraw)"
        for h, b in ROLLOUT_READINGS[1:]:
            m = f"{label} ({h}, {b})"
            if m in ms and ref in ms:
                out.append((m, ref))
    return out


def format_table(name: str, results: dict, paper: dict, rows=None, floor=None, n_steps=None) -> str:
    """The table as text: per row its basis (value at T, mission average, window, detect time),
    mean ± std (n) per method, the paper's number in brackets only where it is keyed to the same
    metric (agents/experiments/paper.py), the floor beside detect times, a warning under
    FEW_TRIALS trials."""
    methods = list(results)
    rows = rows or [k for k in results[methods[0]] if k != "wall_s"]
    w = max(len(r) for r in rows) + 2
    bw = max(len(basis(r, n_steps)) for r in rows) + 2
    ns = sorted({s["n"] for res in results.values() for s in res.values() if isinstance(s, dict) and "n" in s})
    lines = [f"{name}: mean ± std over trials (n = {', '.join(map(str, ns))}); the paper's in brackets, "
             f"only beside a value of the same basis"]
    if ns and ns[0] < FEW_TRIALS:
        lines.append(f"WARNING: only {ns[0]} trials: intervals and tests are weak under {FEW_TRIALS}")
    lines.append(" " * (w + bw) + "".join(f"{m:>34s}" for m in methods) + ("   floor" if floor else ""))
    for r in rows:
        cells = []
        for m in methods:
            s = results[m].get(r)
            if s is None:
                cells.append(f"{'-':>34s}")
                continue
            p = paper.get(m, {}).get(r)
            ps = f" [{p['mean']:.2f}±{p['std']:.2f}]" if p else ""
            cens = f" ({s['n_censored']} cens.)" if s.get("n_censored") else ""
            cells.append(f"{s['mean']:8.2f} ± {s['std']:6.2f}{cens}{ps}".rjust(34))
        fl = ""
        if floor and r.startswith("detect_time_"):
            k, _, rad = r[len("detect_time_"):].partition("@r")
            f = (floor.get("floor_at", {}).get(rad) if rad else floor.get("floor")) or {}
            fl = f"   {f[k]:g}" if k in f else ""
        lines.append(f"{r:<{w}s}{basis(r, n_steps):<{bw}s}" + "".join(cells) + fl)
    return "\n".join(lines)


def format_paired(doc: dict, rows) -> str:
    """Paired differences A - B: mean [95% interval] p_holm, a win marked '*' (Holm-adjusted p <
    0.05 and an interval excluding zero); families are one metric over the table's pairs."""
    lines = ["paired differences A - B: mean [95% CI] p (Holm); * a win (p_holm < 0.05, CI excludes 0)"]
    for pair, res in doc.items():
        lines.append(f"  {pair}")
        for r in rows:
            c = res.get(r)
            if c is None:
                continue
            p = c.get("p_holm")
            ps = "   -  " if p is None else f"{p:.3g}"
            lines.append(f"    {r:<34s}{c['mean_diff']:9.2f} [{c['ci95'][0]:8.2f}, {c['ci95'][1]:8.2f}]  "
                         f"p_holm {ps}{' *' if c.get('win') else ''}  (n {c['n']})")
    return "\n".join(lines)


def mean_interval(c: np.ndarray, resamples: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """95 % percentile-bootstrap interval of the mean over trials (rows of `c`, one column per
    mission time), all columns at once and seeded. A percentile interval stays inside the values
    the trials took (a regret curve's band never dips below 0 %), unlike mean +- t s / sqrt(n)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, c.shape[0], size=(resamples, c.shape[0]))
    means = c[idx].mean(axis=1)  # (resamples, T)
    return np.percentile(means, 2.5, axis=0), np.percentile(means, 97.5, axis=0)


def plot_curves(trials: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agents.results.metric_names import metric_label

    fig, axes = plt.subplots(1, 4, figsize=(18, 4.4))
    for method in dict.fromkeys(t["method"] for t in trials):
        ts = [t for t in trials if t["method"] == method and t["curves"]]
        if not ts:
            continue
        for ax, k in zip(axes, METRIC_KEYS):
            c = np.array([t["curves"][k] for t in ts])
            x = np.arange(1, c.shape[1] + 1)
            m = c.mean(0)
            ax.plot(x, m, label=f"{method} (n = {len(ts)})")
            if len(ts) > 1:  # the 95 % interval of the mean, not the trials' spread
                lo, hi = mean_interval(c)
                ax.fill_between(x, lo, hi, alpha=0.2)
            ax.set_title(metric_label(k))
            ax.set_xlabel("mission time (steps)")
            ax.set_ylabel("percent")
    axes[0].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def format_faults(agg: dict) -> str:
    """One row per fault condition: detect times and terminal regret, mean ± std (censored)."""
    cols = [f"detect_time_{k}" for k in range(1, 5)] + ["terminal_regret_pct"]
    lines = [f"{'condition':<20s}" + "".join(f"{c:>24s}" for c in cols)]
    for cond, res in agg.items():
        lines.append(f"{cond:<20s}" + "".join(mean_std_cell(res[c], 2, 24) for c in cols))
    return "\n".join(lines)


def plot_faults(agg: dict, path: Path, trials: int) -> None:
    """Time to detect k hotspots and terminal regret per fault condition (mean ± std)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = list(agg)
    x = np.arange(len(conds))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(15, 4.5))
    for k in range(1, 5):
        m = [agg[c][f"detect_time_{k}"]["mean"] for c in conds]
        sd = [agg[c][f"detect_time_{k}"]["std"] for c in conds]
        ax1.errorbar(x + 0.08 * (k - 2.5), m, yerr=sd, fmt="o-", capsize=3, label=f"{k} hotspot(s)")
    ax1.set_ylabel("time to detect (censored at the budget)")
    ax2.bar(x, [agg[c]["terminal_regret_pct"]["mean"] for c in conds],
            yerr=[agg[c]["terminal_regret_pct"]["std"] for c in conds], capsize=3)
    ax2.set_ylabel("terminal regret (%)")
    for ax in (ax1, ax2):
        ax.set_xticks(x, conds, rotation=30, ha="right")
    ax1.legend()
    fig.suptitle(f"4-robot Voronoi fleet under communication faults, {trials} trials each")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fleet_floor(overrides: dict, fields: list[str]) -> dict:
    """`floor` {k: fewest steps to detect k hotspots from the fleet's starts} at the detection
    radius (field/floor.py), `floor_at` {radius: {k: steps}} at the radii of `detect_times_at`,
    and `floor_basis` (starts, radius, step, hotspots). Over a field family: the mean over the
    trials' fields (`floor_by_field` has each)."""
    from agents.plan.setups import default_starts
    from agents.results.summary import DETECT_RADII
    from field.floor import detection_floor
    from field.metrics import DEFAULT_DETECT_RADIUS
    from field.spec import load_field

    cfg = MissionConfig(**dict(overrides, mission="floor")).validated()
    radius = cfg.detect_radius or DEFAULT_DETECT_RADIUS
    radii = sorted({radius, *DETECT_RADII})
    per = {}
    for spec in dict.fromkeys(fields):
        fld = load_field(spec)
        starts = default_starts(MissionConfig(**dict(overrides, field=spec, mission="floor")).validated(), fld.box)
        hs = fld.hotspots(4)
        per[spec] = {"starts": [list(p) for p in starts], "hotspots": hs.tolist(),
                     "at": {f"{r:g}": detection_floor(starts, hs, r, cfg.step) for r in radii}}

    def mean_over(r):
        ks = sorted({k for p in per.values() for k in p["at"][f"{r:g}"]})
        vals = {k: [p["at"][f"{r:g}"][k] for p in per.values() if k in p["at"][f"{r:g}"]] for k in ks}
        return {str(k): (v[0] if len(per) == 1 else float(np.mean(v))) for k, v in vals.items()}

    out = {"floor": mean_over(radius), "floor_at": {f"{r:g}": mean_over(r) for r in radii},
           "floor_basis": {"radius": radius, "step": cfg.step, "fields": len(per),
                           "what": "fewest mission steps for any robot, from the fleet's starts at one step per "
                                   "mission time, to come within the radius of k distinct hotspots (field/floor.py)"}}
    if len(per) == 1:
        p = next(iter(per.values()))
        out["floor_basis"].update(starts=p["starts"], hotspots=p["hotspots"])
    else:
        out["floor_by_field"] = {s: p["at"][f"{radius:g}"] for s, p in per.items()}
    return out


def trial_fields(a: ExperimentOptions, n_trials: int, default_field) -> list[str] | None:
    """The field of each trial under `--fields FAMILY:A-B` (None without it); exit 2 if it
    disagrees with `--trials` or comes with `--field`."""
    if not a.fields:
        return None
    m = _FAMILY.match(a.fields)
    if not m:
        raise ConfigError(f"--fields expects FAMILY:A-B with FAMILY gp or bumps (e.g. gp:0-19 or "
                          f"gp:0-19,lengthscale=4), got {a.fields!r}")
    fam, lo, hi, opts = m.group(1), int(m.group(2)), int(m.group(3)), m.group(4)
    if hi < lo:
        raise ConfigError(f"--fields {a.fields}: the range {lo}-{hi} is empty")
    if a.field:
        raise ConfigError("--fields and --field together: a family gives every trial its own field")
    if a.trials is not None and a.trials != hi - lo + 1:
        raise ConfigError(f"--trials {a.trials} disagrees with --fields {a.fields} ({hi - lo + 1} fields, one per trial)")
    return [f"{fam}:{lo + i}{opts}" for i in range(hi - lo + 1)]


def experiment_main(a: ExperimentOptions) -> int:
    name = a.name
    methods, default_trials, needs_processes = _methods(name, a)
    kernels = kernel_list(a.kernel)
    if len(kernels) == 1:  # the GP's kernel of every method (BST's curves and final fit too)
        methods = {m: dict(o, kernel=kernels[0]) for m, o in methods.items()}
    elif kernels:  # the kernel study: every method under each kernel, "METHOD (KERNEL)", paired
        methods = {f"{m} ({k})": dict(o, kernel=k) for m, o in methods.items() for k in kernels}
    if a.methods:
        unknown = [m for m in a.methods if m not in methods]
        if unknown:
            raise ConfigError(f"--methods: {unknown[0]!r} is not a method of {name} ({', '.join(methods)})")
        methods = {m: methods[m] for m in a.methods}
    if a.starts:  # the same starts for every method (checked with the configuration)
        methods = {m: dict(o, starts=[list(p) for p in a.starts]) for m, o in methods.items()}
    fields = trial_fields(a, a.trials, None)
    trials = len(fields) if fields else (default_trials if a.trials is None else a.trials)
    if trials < 1:
        raise ConfigError(f"--trials must be >= 1, got {trials}")
    if a.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {a.jobs}")
    if a.scheduler and a.jobs != 1:
        raise ConfigError("--jobs and --scheduler together: the cluster decides how many trials run at once")
    in_process = (not needs_processes) or a.in_process
    if a.jobs > 1 and not in_process:
        raise ConfigError(f"--jobs {a.jobs}: {name}'s trials are fleets of robot processes, run one at a time "
                          f"(their processes already share the cores); add --in-process to run them in parallel")
    curves = name != "faults"  # the fault study reports detect times and end metrics only
    out = Path(a.out or Path("runs") / f"experiment-{name}")
    out.mkdir(parents=True, exist_ok=True)
    seeds = [a.seed + i for i in range(trials)]
    tasks = [make_task(m, i, s, fields[i] if fields else o["field"], o, in_process, curves, str(out))
             for m, o in methods.items() for i, s in enumerate(seeds)]
    for t in tasks[::trials]:  # every method's configuration is checked before any time is spent
        MissionConfig(**dict(t["overrides"], mission="check")).validated()
    # the experiment's identity leaves out how many trials it has (each trial's own key names its
    # seed, field and configuration), so `--resume --trials K` with a larger K runs only the new ones
    ident = {"experiment": name, "methods": {m: {k: v for k, v in o.items() if k not in ("seed", "field")}
                                             for m, o in methods.items()},
             "in_process": in_process, "curves": curves}
    store = TrialStore(out, config_hash(ident), resume=a.resume)
    # seed-major: a study cut short (or resumed) holds every method on its first trials, paired
    todo = sorted((t for t in tasks if trial_key(t) not in store.done), key=lambda t: t["trial"])
    where = f"Dask scheduler {a.scheduler}" if a.scheduler else (
        "in process" if in_process else "robot processes over Zenoh") + (f", {a.jobs} at a time" if a.jobs > 1 else "")
    log(f"experiment {name}: {len(methods)} methods x {trials} trials ({where})"
        + (f"; resuming: {len(tasks) - len(todo)} done, {len(todo)} to run" if a.resume else ""))
    t0 = time.perf_counter()
    failures = []
    if todo:
        from agents.experiments import cluster

        unfit = carry_kernel(todo)
        failed_early = [(t, None, unfit[t["field"]]) for t in todo if t["field"] in unfit]
        todo = [t for t in todo if t["field"] not in unfit]
        if a.scheduler:
            client = cluster.connect(a.scheduler)
            runner = cluster.run_cluster(todo, client)
        else:
            client, runner = None, cluster.run_local(todo, a.jobs)
        runner = itertools.chain(failed_early, runner)
        try:
            with Progress(len(todo) + len(failed_early), json_mode=a.json) as bar:
                for task, result, error in runner:
                    key = trial_key(task)
                    if error is None:
                        store.add(key, result)
                        bar.done(f"{task['method']} seed {task['seed']}: {_brief(result)}")
                    else:
                        store.add(key, error={"method": task["method"], "seed": task["seed"], "error": error})
                        failures.append({"method": task["method"], "seed": task["seed"], "error": error})
                        bar.done(f"{task['method']} seed {task['seed']}: FAILED {error}", failed=True)
        finally:
            if client is not None:
                client.close()
    order = {m: k for k, m in enumerate(methods)}
    results = sorted((store.done[trial_key(t)] for t in tasks if trial_key(t) in store.done),
                     key=lambda r: (order[r["method"]], r["trial"]))
    failures.sort(key=lambda f: (order[f["method"]], f["seed"]))
    windows, points = (WINDOWS, POINTS) if methods and next(iter(methods.values())).get("robots", 4) == 1 else ((), ())
    if name == "bandwidth" and results:  # the mission averages the budget shows in
        windows = ((1, results[0]["n_steps"]),)
    doc = {"experiment": name, "trials": trials, "seeds": seeds,
           "fields": [{"trial": i, "field": f, "digest": d} for i, f, d in
                      sorted({(r["trial"], r["field"], r["field_digest"]) for r in results})],
           "results": aggregate(results, windows, points) if results else {},
           "paired": paired(results, seed=a.seed, windows=windows, points=points,
                            pairs=pairs_of(name, methods)) if results else {},
           "paper": paper_for(name, methods), "failures": failures,
           "provenance": provenance(a),
           "wall_s": time.perf_counter() - t0}
    if needs_processes:  # fleet tables: the geometric floor of the detect times (field/floor.py)
        doc.update(fleet_floor(next(iter(methods.values())), fields or [next(iter(methods.values()))["field"]]))
    n_steps = results[0]["n_steps"] if results else None
    doc["basis"] = {k: basis(k, n_steps) for k in dict.fromkeys(
        k for res in doc["results"].values() for k in res)}  # what each metric's value is
    doc["n_steps"] = n_steps
    few = sorted({s["n"] for res in doc["results"].values() for s in res.values()
                  if isinstance(s, dict) and "n" in s})
    doc["warnings"] = ([f"only {few[0]} trials: intervals and tests are weak under {FEW_TRIALS}"]
                       if few and few[0] < FEW_TRIALS else [])
    doc["statistics"] = ("paired: mean of A - B over shared trials, 95% percentile bootstrap interval, exact two-sided "
                         "Wilcoxon signed-rank p (ties and zeros handled), p_holm Holm-Bonferroni over one metric's "
                         "pairs in this table; win = p_holm < 0.05 and an interval excluding zero")
    if name == "bandwidth":
        from agents.experiments import bandwidth_study

        doc["bytes"] = bandwidth_study.byte_counts(results)
    (out / "results.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out / "trials.json").write_text(json.dumps(results) + "\n")
    if results:
        if name == "faults":
            plot_faults(doc["results"], out / "faults.png", trials)
        elif name == "bandwidth":
            from agents.experiments import bandwidth_study

            bandwidth_study.plot_bandwidth(doc["results"], out / "bandwidth.png", trials)
        elif any(r["curves"] for r in results):
            plot_curves(results, out / "curves.png", f"{name}: mean over {trials} trials, 95 % bootstrap interval of the mean")
    if a.json:
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
    elif results:
        if name == "bandwidth":
            from agents.experiments import bandwidth_study

            print(bandwidth_study.format_bandwidth(doc["results"], doc["bytes"]))
        else:
            print(format_faults(doc["results"]) if name == "faults" else
                  format_table(name, doc["results"], doc["paper"], rows=_rows(name, doc["results"]),
                               floor=doc if "floor" in doc else None, n_steps=n_steps))
        if doc["paired"]:
            from agents.results.results_tables import text as result_text

            print(result_text(doc, keys=_rows(name, doc["results"]), paired_only=True))
        print(f"wrote {out}/results.json")
    if failures:
        log(f"experiment {name}: {len(failures)} of {len(tasks)} trials failed (see 'failures' in {out}/results.json); "
            f"first: {failures[0]['method']} seed {failures[0]['seed']}: {failures[0]['error']}")
        return 1
    return 0


def provenance(a) -> dict:
    """Where the numbers were made: versions and numerics (logs/provenance.py). With
    --scheduler the trials ran on the cluster's workers, whose kernels this process cannot see."""
    import scipy.linalg  # noqa: F401  (loaded, so that scipy's own OpenBLAS is named too)

    try:  # and numba, which compiled the planner's kernels in the trials, for its CPU name
        import numba  # noqa: F401
    except ImportError:
        pass

    from logs import provenance as prov

    return {"versions": prov.versions(), "numerics": prov.numerics(),
            "where": f"Dask workers of {a.scheduler} (numerics: this client's)" if a.scheduler else "this host"}


class Progress:
    """Trials done, failures, elapsed and estimated time left, on stderr: a tqdm bar on a
    terminal, plain lines otherwise (and always with --json on a non-terminal stderr)."""

    def __init__(self, total: int, json_mode: bool = False):
        self.total, self.n, self.failed = total, 0, 0
        self.t0 = time.perf_counter()
        self.bar = None
        if sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, file=sys.stderr, unit="trial", dynamic_ncols=True)

    def done(self, what: str, failed: bool = False) -> None:
        self.n += 1
        self.failed += failed
        if self.bar is not None:
            self.bar.set_postfix_str(f"failed {self.failed}" if self.failed else "", refresh=False)
            self.bar.update(1)
            return
        el = time.perf_counter() - self.t0
        left = el / self.n * (self.total - self.n)
        log(f"  [{self.n}/{self.total}] {what}  ({el:.0f} s elapsed, ~{left:.0f} s left"
            + (f", {self.failed} failed" if self.failed else "") + ")")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.close()


def _rows(name, agg):
    first = next(iter(agg.values()))
    if name in ("table4", "table5", "faults", "rollouts"):
        return ([k for k in first if k.startswith("detect_time")] + ["terminal_regret_pct"]
                + [k for k in first if k.startswith("terminal_regret_pct@1-")])
    if name == "partitions":
        return [k for k in first if k.startswith("detect_time")] + list(METRIC_KEYS)
    if name == "table3":
        return [k for k in first if "@" in k] + list(METRIC_KEYS) + ["wall_s"]
    return list(METRIC_KEYS) + [k for k in first if "@" in k]


def _brief(r) -> str:
    m = r["metrics"]
    dt = r["detect_times"]
    return (f"regret {m['terminal_regret_pct']:.2f}%, distance {m['distance_pct']:.2f}%, detect {dt}, "
            f"{r['wall_s']:.1f}s")

