"""`hotspot experiment NAME`: the paper's tables over many seeded trials, beside its numbers.

A trial is one mission with seed = base seed + trial index. Single-robot tables (I-III) run the
robot in-process (agents/programs/inprocess.py, the same Robot code the processes run); fleet tables (IV-VI) run
real robot processes over Zenoh unless `--in-process` is given.

Metric names (BRIEF): `NAME` at the full budget (after the final hyperparameter fit), `NAME@a-b`
the per-step curve averaged over mission times a..b, `detect_time_k` the time to detect k
hotspots (a trial that never does counts the budget; `n_censored` says how many).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

from agents.programs.config import ConfigError, MissionConfig, fresh_mission_name
from agents.programs.outcome import METRIC_KEYS
from agents.programs.paper import PAPER

WINDOWS = ((1, 100), (101, 200), (201, 350))


def log(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


# ---------------------------------------------------------------------- the experiments
def _methods(name: str, a) -> tuple[dict[str, dict], int, bool]:
    """{METHOD: config overrides}, default trials, whether trials need robot processes."""
    fld = a.field
    if name == "table1":
        base = {"robots": 1, "field": fld or "synthetic", "budget": a.budget or 350}
        return {"BST": dict(base, planner="bst"), "TrueGP-MCTS": dict(base, planner="mcts")}, 10, False
    if name == "table2":
        if not fld or not fld.startswith("chlorophyll:"):
            raise ConfigError("table2 needs --field chlorophyll:PATH (a NASA NEO MY1DMW_CHLORA CSV, see docs/fields.md)")
        base = {"robots": 1, "field": fld, "budget": a.budget or 350}
        return {"BST": dict(base, planner="bst"), "TrueGP-MCTS": dict(base, planner="mcts")}, 10, False
    if name == "table3":
        base = {"robots": 1, "field": fld or "synthetic", "budget": a.budget or 350, "planner": "mcts"}
        return {"AdaptGP-MCTS": dict(base, gp="adapt"), "OptGP-MCTS": dict(base, gp="opt"),
                "TrueGP-MCTS": dict(base, gp="true")}, 20, False
    if name in ("table4", "table5"):
        base = {"robots": 4 if name == "table4" else 3, "field": fld or "synthetic", "budget": a.budget or 130}
        if a.epoch_steps:
            base["epoch_steps"] = a.epoch_steps
        return {"No Partition": dict(base, partition="none"), "Voronoi": dict(base, partition="voronoi")}, 15, True
    if name == "table6":
        if not fld or not fld.startswith("chlorophyll:"):
            raise ConfigError("table6 needs --field chlorophyll:PATH (see docs/fields.md)")
        base = {"robots": 4, "field": fld, "budget": a.budget or 130}
        if a.epoch_steps:
            base["epoch_steps"] = a.epoch_steps
        return {"BST": dict(base, planner="bst"), "No Partition": dict(base, partition="none"),
                "Voronoi": dict(base, partition="voronoi")}, 10, True
    if name == "partitions":
        base = {"robots": 4, "field": fld or "synthetic", "budget": a.budget or 130, "partition": "voronoi"}
        if a.epoch_steps:
            base["epoch_steps"] = a.epoch_steps
        return {"No Partition": dict(base, partition="none"),
                "Voronoi (positions)": dict(base, generators="positions"),
                "Voronoi (centroids)": dict(base, generators="centroids"),
                "Voronoi (lloyd)": dict(base, generators="lloyd")}, 15, True
    if name == "faults":
        base = {"robots": 4, "field": fld or "synthetic", "budget": a.budget or 130, "partition": "voronoi"}
        if a.epoch_steps:
            base["epoch_steps"] = a.epoch_steps
        n_epochs = -(-base["budget"] // base.get("epoch_steps", MissionConfig.epoch_steps))
        mid = (n_epochs // 4, n_epochs // 4 + n_epochs // 2 - 1)  # the middle half of the surfacings
        conds = {f"dropout {p:g}": {"dropout": p} for p in (0.0, 0.1, 0.3, 0.5, 0.7, 0.9)}
        conds["burst"] = {"burst": {"p_gb": 0.2, "p_bg": 0.4, "loss_good": 0.0, "loss_bad": 0.9}}
        conds["partition 2+2"] = {"partitions": [{"groups": [[0, 1], [2, 3]], "epochs": list(mid)}]}
        conds["blackout"] = {"blackout": {"1": list(range(mid[0], mid[1] + 1))}}
        conds["crash at half time"] = {"crash": {"1": base["budget"] // 2}}
        return {k: dict(base, faults=v) for k, v in conds.items()}, 10, True
    raise ConfigError(f"unknown experiment {name!r}: table1, table2, table3, table4, table5, table6, partitions, "
                      f"faults")


def run_trial(job: tuple) -> dict:
    """One mission; returns its metrics, curves, detect times and costs (picklable)."""
    method, overrides, seed, in_process, out, curves = job
    from agents.programs.inprocess import simulate
    from field.spec import load_field

    cfg = MissionConfig(**dict(overrides, seed=seed, mission=fresh_mission_name())).validated()
    fld = load_field(cfg.field)
    t0 = time.perf_counter()
    if in_process:
        res = simulate(cfg, fld, curves=curves)
    else:
        from agents.programs.runner import FleetRun

        class _A:  # the flags FleetRun reads
            listen = zenoh_config = key_file = None
            external = []

        d = Path(out) / "trials" / f"{method.replace(' ', '_')}-{seed}"
        d.mkdir(parents=True, exist_ok=True)
        (d / "config.json").write_text(cfg.to_json())
        res = FleetRun(cfg, _A(), d, fld).run()
        (d / "summary.json").write_text(json.dumps(res, indent=2) + "\n")
    wall = time.perf_counter() - t0
    return {"method": method, "seed": seed, "metrics": res["metrics"], "curves": res.get("curves"),
            "detect_times": res["detect_times"], "n_steps": cfg.n_steps, "wall_s": wall,
            "comms": res.get("comms")}


# ---------------------------------------------------------------------- aggregation
def _stat(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)}


def aggregate(trials: list[dict], windows=WINDOWS) -> dict:
    out: dict[str, dict] = {}
    for method in dict.fromkeys(t["method"] for t in trials):
        ts = [t for t in trials if t["method"] == method]
        res = {k: _stat([t["metrics"][k] for t in ts]) for k in METRIC_KEYS}
        n_steps = ts[0]["n_steps"]
        if ts[0]["curves"]:
            for a, b in windows:
                if b > n_steps:
                    continue
                for k in METRIC_KEYS:
                    res[f"{k}@{a}-{b}"] = _stat([np.mean(t["curves"][k][a - 1:b]) for t in ts])
        for i in range(len(ts[0]["detect_times"])):
            vals = [t["detect_times"][i] for t in ts]
            cens = sum(v is None for v in vals)
            s = _stat([n_steps if v is None else v for v in vals])
            s["n_censored"] = cens
            res[f"detect_time_{i + 1}"] = s
        res["wall_s"] = _stat([t["wall_s"] for t in ts])
        out[method] = res
    return out


def format_table(name: str, results: dict, paper: dict, rows=None) -> str:
    methods = list(results)
    rows = rows or [k for k in results[methods[0]] if k != "wall_s"]
    w = max(len(r) for r in rows) + 2
    lines = [f"{name}: mean ± std over trials (paper's in brackets)",
             " " * w + "".join(f"{m:>34s}" for m in methods)]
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
        lines.append(f"{r:<{w}s}" + "".join(cells))
    return "\n".join(lines)


def plot_curves(trials: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(18, 4))
    for method in dict.fromkeys(t["method"] for t in trials):
        ts = [t for t in trials if t["method"] == method and t["curves"]]
        if not ts:
            continue
        for ax, k in zip(axes, METRIC_KEYS):
            c = np.array([t["curves"][k] for t in ts])
            x = np.arange(1, c.shape[1] + 1)
            m, s = c.mean(0), c.std(0)
            ax.plot(x, m, label=method)
            ax.fill_between(x, m - s, m + s, alpha=0.2)
            ax.set_title(k.replace("_pct", " (%)").replace("_", " "))
            ax.set_xlabel("mission time")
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
        cells = []
        for c in cols:
            st = res[c]
            cens = f" ({st['n_censored']}c)" if st.get("n_censored") else ""
            cells.append(f"{st['mean']:.2f} ± {st['std']:.2f}{cens}".rjust(24))
        lines.append(f"{cond:<20s}" + "".join(cells))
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


def experiment_main(a) -> int:
    name = a.name
    methods, default_trials, needs_processes = _methods(name, a)
    if a.methods:
        unknown = [m for m in a.methods if m not in methods]
        if unknown:
            raise ConfigError(f"--methods: {unknown[0]!r} is not a method of {name} ({', '.join(methods)})")
        methods = {m: methods[m] for m in a.methods}
    trials = default_trials if a.trials is None else a.trials
    if trials < 1:
        raise ConfigError(f"--trials must be >= 1, got {trials}")
    if a.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {a.jobs}")
    in_process = (not needs_processes) or a.in_process
    if a.jobs > 1 and not in_process:
        raise ConfigError(f"--jobs {a.jobs}: {name}'s trials are fleets of robot processes, run one at a time "
                          f"(their processes already share the cores); add --in-process to run them in parallel")
    # the fault study reports detect times and end-of-mission metrics: no per-step curves
    curves = name != "faults"
    out = Path(a.out or Path("runs") / f"experiment-{name}")
    out.mkdir(parents=True, exist_ok=True)
    seeds = [a.seed + i for i in range(trials)]
    jobs = [(m, o, s, in_process, str(out), curves) for m, o in methods.items() for s in seeds]
    # Validate every configuration before spending any time.
    for m, o, s, *_ in jobs[:len(methods)]:
        MissionConfig(**dict(o, seed=s)).validated()
    log(f"experiment {name}: {len(methods)} methods x {trials} trials "
        f"({'in-process' if in_process else 'robot processes over Zenoh'}), jobs {a.jobs}")
    t0 = time.perf_counter()
    results = []
    if a.jobs > 1 and in_process:
        with mp.get_context("spawn").Pool(a.jobs) as pool:
            for i, r in enumerate(pool.imap(run_trial, jobs), 1):
                results.append(r)
                log(f"  [{i}/{len(jobs)}] {r['method']} seed {r['seed']}: {_brief(r)}")
    else:
        for i, job in enumerate(jobs, 1):
            r = run_trial(job)
            results.append(r)
            log(f"  [{i}/{len(jobs)}] {r['method']} seed {r['seed']}: {_brief(r)}")
    agg = aggregate(results)
    doc = {"experiment": name, "trials": trials, "seeds": seeds, "results": agg, "paper": PAPER.get(name, {}),
           "wall_s": time.perf_counter() - t0}
    (out / "results.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out / "trials.json").write_text(json.dumps(results) + "\n")
    if name == "faults":
        plot_faults(agg, out / "faults.png", trials)
    elif any(r["curves"] for r in results):
        plot_curves(results, out / "curves.png", f"{name}: mean ± std over {trials} trials")
    if a.json:
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
    else:
        if name == "faults":
            print(format_faults(agg))
        else:
            print(format_table(name, agg, PAPER.get(name, {}), rows=_rows(name, agg)))
        print(f"wrote {out}/results.json" + (f" and {out}/faults.png" if name == "faults" else f" and {out}/curves.png" if any(r["curves"] for r in results) else ""))
    return 0


def _rows(name, agg):
    first = next(iter(agg.values()))
    if name in ("table4", "table5", "faults"):
        return [k for k in first if k.startswith("detect_time")] + ["terminal_regret_pct"]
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

