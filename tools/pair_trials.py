"""Paired comparisons across experiment outputs: `python tools/pair_trials.py LABEL=DIR ... --ref LABEL`.

Each DIR is an experiment's output (its trials.json). Trials are matched across the labels by
(method, field, seed), so runs that differ only in one option (e.g. `--kernel`) pair trial by
trial; every label is compared with the reference label on every metric the trials share, with
agents/experiments/stats.py's paired statistics (mean difference, 95% bootstrap interval, exact
signed-rank p) and Holm-Bonferroni over one metric's comparisons. Prints JSON on stdout.

`--kernel-study DIR ...` pools kernel studies (`hotspot experiment ... --kernel se,matern32,...`,
methods "METHOD (KERNEL)"): the label is each trial's kernel and the method its METHOD, so the
same method's trials pair across kernels over every DIR's fields and seeds (e.g. the five
chlorophyll files' Table II runs, 50 pairs per method):

    python tools/pair_trials.py --kernel-study --ref se runs/regenerate/kernels-table2-*
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.experiments.stats import compare, holm_families, trial_metrics  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", metavar="LABEL=DIR", help="(with --kernel-study: DIR)")
    p.add_argument("--kernel-study", action="store_true", help="label = the kernel of 'METHOD (KERNEL)'")
    p.add_argument("--ref", required=True, help="the label every other one is compared with")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--method", default=None, help="only the trials of this method")
    a = p.parse_args(argv)
    by = {}
    for spec in a.runs:
        label, _, d = spec.partition("=") if not a.kernel_study else ("", "", spec)
        if not a.kernel_study and not d:
            sys.exit(f"pair_trials: error: {spec!r}: expected LABEL=DIR")
        try:
            trials = json.loads((Path(d) / "trials.json").read_text())
        except (OSError, ValueError) as e:
            sys.exit(f"pair_trials: error: {Path(d) / 'trials.json'}: {getattr(e, 'strerror', None) or e}")
        for t in trials:
            method = t["method"]
            if a.kernel_study:
                method, _, k = method.rpartition(" (")
                label = k.rstrip(")")
            if a.method is not None and method != a.method:
                continue
            by.setdefault(label, {})[(method, t["field"], t["seed"])] = trial_metrics(t)
    if a.ref not in by:
        sys.exit(f"--ref {a.ref!r} is not one of the labels {sorted(by)}")
    out = {}
    for j, label in enumerate(k for k in by if k != a.ref):
        shared = sorted(set(by[label]) & set(by[a.ref]))
        groups = sorted({i[0] for i in shared}) if a.kernel_study else [None]
        for g, method in enumerate(groups):  # the kernel study: one comparison per method
            rows = [i for i in shared if method is None or i[0] == method]
            keys = [k for k in by[a.ref][rows[0]] if all(k in by[label][i] and k in by[a.ref][i] for i in rows)]
            res = {}
            for m, k in enumerate(keys):
                d = np.array([by[label][i][k] - by[a.ref][i][k] for i in rows])
                res[k] = compare(d, np.random.default_rng([a.seed, j, m] + ([g] if method else [])))
            out[f"{label} vs {a.ref}" if method is None else f"{method} ({label}) vs {method} ({a.ref})"] = res
    holm_families(out)
    doc = {"pairs_over": "trials matched by (method, field, seed)", "n_by_label": {k: len(v) for k, v in by.items()},
           "paired": out}
    sys.stdout.write(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
