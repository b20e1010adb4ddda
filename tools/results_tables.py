"""README tables from experiment JSON (the `--json` of `hotspot experiment`, or its results.json).

    python tools/results_tables.py RESULTS.json [--rows ROW,...] [--pairs "A vs B",...] [--paper]

One Markdown table: a row per metric, a column per method (mean ± std over trials; the paper's
in brackets with --paper; "c" = trials censored at the budget), then one column per pair of
methods with the mean paired difference and its 95% bootstrap interval, in bold where the
interval excludes zero (the only differences the README calls wins).
"""

from __future__ import annotations

import argparse
import json
import sys


def cell(r: dict, paper: dict | None) -> str:
    s = f"{r['mean']:.2f} ± {r['std']:.2f}"
    if r.get("n_censored"):
        s += f" ({r['n_censored']}c)"
    if paper:
        s += f" [{paper['mean']:.2f} ± {paper['std']:.2f}]"
    return s


def diff(p: dict) -> str:
    """Mean difference [95% CI] (p_holm), bold where it is a win: with `win` in the entry (a
    Holm-adjusted p < 0.05 and an interval excluding zero), else (older files) the interval alone."""
    lo, hi = p["ci95"]
    s = f"{p['mean_diff']:+.2f} [{lo:+.2f}, {hi:+.2f}]"
    if p.get("p_holm") is not None:
        s += f" (p {p['p_holm']:.2g})"
    won = p["win"] if "win" in p else (lo > 0 or hi < 0)
    return f"**{s}**" if won else s


def table(doc: dict, rows=None, pairs=None, with_paper=False) -> str:
    res, paired, paper = doc["results"], doc.get("paired", {}), doc.get("paper", {}) if with_paper else {}
    methods = list(res)
    rows = rows or [k for k in res[methods[0]] if k != "wall_s"]
    pairs = pairs if pairs is not None else list(paired)
    head = ["metric"] + methods + [f"{p.replace(' vs ', ' − ')}" for p in pairs]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k in rows:
        line = [k.replace("_pct", "").replace("_", " ")]
        for m in methods:
            r = res[m].get(k)
            line.append("-" if r is None else cell(r, paper.get(m, {}).get(k)))
        for p in pairs:
            c = paired.get(p, {}).get(k)
            line.append("-" if c is None else diff(c))
        out.append("| " + " | ".join(line) + " |")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("file")
    ap.add_argument("--rows", default=None, help="metrics, comma-separated (default: all)")
    ap.add_argument("--pairs", default=None, help='pairs, comma-separated ("A vs B"; default: all)')
    ap.add_argument("--paper", action="store_true", help="the paper's numbers in brackets")
    a = ap.parse_args()
    with open(a.file) as f:
        doc = json.load(f)
    rows = a.rows.split(",") if a.rows else None
    pairs = a.pairs.split(",") if a.pairs is not None else None
    print(table(doc, rows, [p for p in pairs if p] if pairs is not None else None, a.paper))
    return 0


if __name__ == "__main__":
    sys.exit(main())
