"""`hotspot experiment bandwidth`: how many bytes per surfacing a fleet needs, and what to send first.

Methods: a 4-robot Voronoi fleet (130 steps) under a byte budget per directed link and surfacing
(`[bandwidth] bytes`, comms/faults.py) of 340, 1,024, 4,096 and 16,384 bytes, each with every
send order (`--send-order`, comms/send_order.py), beside the unlimited link; all on the binary
wire, and the unlimited link once more on the JSON wire (what the same mission costs in JSON
bytes). The reconciliation after the mission is unbudgeted (the robots are recovered), so every
trial ends with every survivor holding every sample: the budget shows in what the robots knew
*during* the mission, hence in detection times and mission-average regret, not in the final
estimate alone. Besides the experiment's usual results and paired statistics, `bytes`
{METHOD: {bytes_sent, bytes_offered, bytes_delivered, held_back}} (means and stds over trials,
summed over links) says what each budget let through, and `bandwidth.png` plots the time to
detect the first and the last hotspot against the budget, one line per send order.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.experiments.stats import mean_std_cell
from comms.send_order import ORDERS

BUDGETS = (340, 1024, 4096, 16384)
UNLIMITED = "unlimited"
UNLIMITED_JSON = "unlimited (json)"


def method_name(budget: int, order: str) -> str:
    return f"{budget} B {order}"


def methods(base: dict) -> dict[str, dict]:
    """{METHOD: config overrides} (see the module docstring)."""
    out = {}
    for b in BUDGETS:
        for o in ORDERS:
            out[method_name(b, o)] = dict(base, faults={"bandwidth": {"bytes": b}}, send_order=o)
    out[UNLIMITED] = dict(base)
    out[UNLIMITED_JSON] = dict(base, wire="json")
    return out


def _stat(v) -> dict:
    v = np.asarray(v, dtype=float)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "n": int(len(v))}


def byte_counts(results: list[dict]) -> dict:
    """{METHOD: {bytes_sent, bytes_offered, bytes_delivered, held_back: {mean, std, n}}}."""
    out: dict[str, dict] = {}
    for method in dict.fromkeys(r["method"] for r in results):
        rs = [r for r in results if r["method"] == method and r.get("comms")]
        if not rs:
            continue
        links = [r["comms"].get("links") or {} for r in rs]
        row = {"bytes_sent": _stat([r["comms"]["bytes_sent"] for r in rs])}
        for k in ("bytes_offered", "bytes_delivered", "held_back"):
            row[k] = _stat([sum(v.get(k, 0) for v in ls.values()) for ls in links])
        out[method] = row
    return out


def format_bandwidth(agg: dict, nbytes: dict) -> str:
    cols = [k for k in next(iter(agg.values())) if k.startswith("detect_time_") and "@" not in k]
    cols += [k for k in next(iter(agg.values())) if k.startswith("terminal_regret_pct@1-")]
    w = max(len(m) for m in agg) + 2
    lines = [f"{'method':<{w}s}" + "".join(f"{c:>26s}" for c in cols) + f"{'bytes_sent':>12s}{'held_back':>11s}"]
    for m, res in agg.items():
        cells = [mean_std_cell(res[c], 1, 26) for c in cols]
        b = nbytes.get(m, {})
        sent = f"{b['bytes_sent']['mean']:.0f}" if b else "-"
        held = f"{b['held_back']['mean']:.0f}" if b else "-"
        lines.append(f"{m:<{w}s}" + "".join(cells) + f"{sent:>12s}{held:>11s}")
    return "\n".join(lines)


def plot_bandwidth(agg: dict, path: Path, trials: int) -> None:
    """Time to detect the first and the last hotspot against the budget, a line per send order
    (the unlimited link as a band: mean ± std)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = sorted(int(k.rsplit("_", 1)[1]) for k in next(iter(agg.values()))
                if k.startswith("detect_time_") and "@" not in k)
    shown = [ks[0], ks[-1]] if len(ks) > 1 else ks
    fig, axes = plt.subplots(1, len(shown), figsize=(6.5 * len(shown), 4.5), squeeze=False)
    for ax, k in zip(axes[0], shown):
        key = f"detect_time_{k}"
        for o in ORDERS:
            ms = [method_name(b, o) for b in BUDGETS if method_name(b, o) in agg]
            if not ms:
                continue
            x = [int(m.split()[0]) for m in ms]
            y = [agg[m][key]["mean"] for m in ms]
            sd = [agg[m][key]["std"] for m in ms]
            ax.errorbar(x, y, yerr=sd, fmt="o-", capsize=3, label=o)
        if UNLIMITED in agg:
            mu, sd = agg[UNLIMITED][key]["mean"], agg[UNLIMITED][key]["std"]
            ax.axhspan(mu - sd, mu + sd, color="0.85", zorder=0)
            ax.axhline(mu, color="0.4", ls="--", label="unlimited")
        ax.set_xscale("log", base=2)
        ax.set_xticks(list(BUDGETS), [str(b) for b in BUDGETS])
        ax.set_xlabel("budget per link and surfacing (wire bytes)")
        ax.set_ylabel(f"time to detect {k} hotspot{'s' if k > 1 else ''} (censored at the budget)")
        ax.legend()
    fig.suptitle(f"4-robot Voronoi fleet on narrow links, {trials} trials each (binary wire)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
