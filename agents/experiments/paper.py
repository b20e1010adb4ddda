"""The paper's published numbers (mean, std), keyed by the contract's METHOD and METRIC names.

Each number is keyed to the metric of the same basis, so that a table shows it only beside a
like-for-like value: Tables I, II and VI are mission averages (the text: "the average mission
Percent Terminal Regret, ..."), each metric averaged over t = 1..T, keys `NAME@1-T` (T = 350 for
Tables I and II, 130 for Table VI); Table III's windows are `NAME@a-b` (averaged over mission
times a..b); Tables IV and V are times to detect k hotspots. Weighting Table III's TrueGP
windows by their lengths (100, 100, 150 steps) gives Table I's TrueGP row within a few percent
(terminal regret 5.13 vs 5.40, average cumulative regret 53.1 vs 54.9, RMSE 8.44 vs 8.27,
distance 8.75 vs 9.79): the two tables agree on this reading.
"""

TR, ACR, RMSE, DIST = "terminal_regret_pct", "avg_cumulative_regret_pct", "rmse_pct", "distance_pct"
ROWS = (TR, ACR, RMSE, DIST)


def _cols(values, T):
    """Mission averages over t = 1..T: keys NAME@1-T."""
    return {f"{k}@1-{T}": {"mean": m, "std": s} for k, (m, s) in zip(ROWS, values)}


def _windows(per_window):
    out = {}
    for window, values in per_window.items():
        for k, (m, s) in zip(ROWS, values):
            out[f"{k}@{window}"] = {"mean": m, "std": s}
    return out


def _detect(values):
    return {f"detect_time_{i + 1}": {"mean": m, "std": s} for i, (m, s) in enumerate(values)}


PAPER = {
    # Table I: synthetic field, one robot, budget 350; mission averages.
    "table1": {
        "BST": _cols([(11.7130, 4.8586), (63.6402, 0.7974), (11.9767, 4.2813), (19.7206, 9.3801)], 350),
        "TrueGP-MCTS": _cols([(5.3964, 2.1146), (54.8814, 1.9327), (8.2699, 1.0573), (9.7927, 4.8182)], 350),
    },
    # Table II: chlorophyll, one robot from (-142, 18), budget 350; mission averages.
    "table2": {
        "BST": _cols([(32.21, 16.38), (76.52, 1.01), (26.59, 5.16), (34.54, 12.14)], 350),
        "TrueGP-MCTS": _cols([(26.37, 7.76), (68.1, 1.91), (20.58, 1.08), (16.84, 8.57)], 350),
    },
    # Table III: columns AdaptGP, OptGP, TrueGP (BRIEF's reading); windows of mission time.
    "table3": {
        "AdaptGP-MCTS": _windows({"1-100": [(58.02, 13.10), (59.27, 4.62), (34.33, 4.67), (48.38, 4.13)],
                                  "101-200": [(18.13, 14.51), (62.58, 0.96), (8.92, 1.00), (21.23, 20.68)],
                                  "201-350": [(3.13, 2.07), (62.39, 1.14), (6.36, 0.29), (3.28, 2.84)]}),
        "OptGP-MCTS": _windows({"1-100": [(17.58, 8.30), (53.50, 2.80), (22.19, 4.98), (27.64, 16.46)],
                                "101-200": [(2.33, 3.34), (59.71, 3.12), (5.98, 1.09), (4.38, 7.20)],
                                "201-350": [(0.07, 0.10), (57.19, 1.61), (2.62, 0.38), (0.30, 0.21)]}),
        "TrueGP-MCTS": _windows({"1-100": [(17.15, 3.31), (50.70, 2.46), (21.06, 3.73), (28.88, 5.21)],
                                 "101-200": [(0.56, 0.66), (54.25, 3.85), (4.43, 0.47), (1.10, 1.26)],
                                 "201-350": [(0.17, 0.22), (53.88, 1.11), (2.71, 0.24), (0.44, 0.34)]}),
    },
    # Tables IV and V: time to detect 1..4 hotspots, synthetic field, 4 and 3 robots.
    "table4": {
        "No Partition": _detect([(3.70, 1.15), (25.40, 8.09), (37.40, 6.96), (55.70, 14.10)]),
        "Voronoi": _detect([(4.60, 1.77), (11.40, 5.22), (21.10, 5.70), (34.20, 9.35)]),
    },
    "table5": {
        "No Partition": _detect([(4.73, 2.15), (31.46, 5.73), (50.06, 12.69), (71.13, 15.00)]),
        "Voronoi": _detect([(4.86, 1.88), (11.93, 4.00), (20.53, 8.81), (44.33, 9.80)]),
    },
    # Table VI: chlorophyll, 4 robots, budget 130; mission averages.
    "table6": {
        "BST": _cols([(20.20, 1.91), (77.71, 0.52), (40.14, 0.86), (67.54, 9.49)], 130),
        "No Partition": _cols([(14.10, 9.43), (72.81, 1.60), (22.20, 1.42), (30.81, 13.71)], 130),
        "Voronoi": _cols([(7.34, 2.81), (72.78, 1.59), (18.21, 0.67), (16.57, 1.68)], 130),
    },
}

# The rollout study runs Table IV's fleets under every rollout reading: Table IV's numbers beside each.
PAPER["rollouts"] = {f"{m} ({h}, {b})": PAPER["table4"][m] for m in ("No Partition", "Voronoi")
                     for h in ("mission", "epoch") for b in ("redraw", "stop")}


def basis(metric: str, n_steps: int | None = None) -> str:
    """What a METRIC name's value is: a value at T, a mission average, a window, a value at t,
    a detect time."""
    if metric.startswith("detect_time"):
        return "time to detect k hotspots" + (f" (radius {metric.split('@r')[1]} deg)" if "@r" in metric else "")
    if metric == "wall_s":
        return "seconds"
    if "@" not in metric:
        return "value at T"
    tail = metric.split("@", 1)[1]
    if "-" in tail:
        a, b = tail.split("-")
        if a == "1" and (n_steps is None or int(b) == n_steps):
            return f"mission average t = 1..{b}"
        return f"window t = {a}..{b}"
    return f"value at t = {tail}"
