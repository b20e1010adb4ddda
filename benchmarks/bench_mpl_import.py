"""CPU of importing matplotlib's figure and Agg canvas in fresh processes: through
`mission_plot._figure_and_canvas` (without the artists' set() documentation) and as usual,
alternated round by round, with the one-thread baseline before and after.

    python benchmarks/bench_mpl_import.py [ROUNDS]     # run from the checkout's root
"""
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from baseline import baseline_s  # noqa: E402

CODE = {"hooked": "from agents.results.mission_plot import _figure_and_canvas as f; f()",
        "usual": "import matplotlib.backends.backend_agg, matplotlib.figure"}
#: what a mission's process has loaded before it draws (numpy, the project), then the clock
PRE = "import agents, numpy, time; import agents.results.mission_plot; c = time.process_time(); "


def main() -> None:
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 8
    res = {k: [] for k in CODE}
    b0 = baseline_s()
    for _ in range(rounds):
        for k, c in CODE.items():
            out = subprocess.run([sys.executable, "-c", PRE + c + "; print(time.process_time() - c)"], cwd=ROOT,
                                 capture_output=True, text=True, check=True)
            res[k].append(float(out.stdout))
    b1 = baseline_s()
    print(json.dumps({"baseline_s": [b0, b1], **{k: {"median_s": statistics.median(v), "runs": v}
                                                  for k, v in res.items()}}))


if __name__ == "__main__":
    main()
