"""Table I's TrueGP-MCTS trials with a rollout horizon cap (a study, not a mission option).

    python benchmarks/rollout_study.py --cap 25 [--trials 10] [--seed 0] [--jobs 2] --out DIR

Runs the same trials as ``hotspot experiment table1`` (in-process, same seeds, same per-trial
record, agents/experiments/trials.py) for TrueGP-MCTS only, with ``MCTSParams.max_rollout = cap``
(``--cap 0`` for none: the paper's full remaining budget; ``--rollout-horizon`` and
``--rollout-boundary`` are the mission options for the readings the studies chose), and writes ``DIR/trials.json`` in the experiment's format, so
``benchmarks/paired_trials.py`` can pair it with an experiment run.
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing as mp
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.system.environment import from_environment  # noqa: E402

from_environment()  # one BLAS thread, before numpy loads (as every hotspot entry point)


def _cap_planner(cap: int) -> None:
    """Worker initializer: robots build their planner with max_rollout = cap."""
    import agents.robot as robot
    from agents.planning.mcts import MCTSParams

    robot.MCTSParams = functools.partial(MCTSParams, max_rollout=cap or None)


def main() -> None:
    from agents.experiments.trials import carry_kernel, make_task, run_trial

    ap = argparse.ArgumentParser()
    ap.add_argument("--cap", type=int, required=True)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    opts = {"robots": 1, "field": "synthetic", "budget": 350, "planner": "mcts"}  # as table1
    jobs = [make_task("TrueGP-MCTS", i, a.seed + i, "synthetic", opts, in_process=True, curves=True, out=str(out))
            for i in range(a.trials)]
    carry_kernel(jobs)  # the field's TrueGP kernel fitted once, here
    with mp.get_context("spawn").Pool(a.jobs, initializer=_cap_planner, initargs=(a.cap,)) as pool:
        results = pool.map(run_trial, jobs)
    (out / "trials.json").write_text(json.dumps(results) + "\n")
    print(f"wrote {out / 'trials.json'} ({len(results)} trials, max_rollout {a.cap or None})")


if __name__ == "__main__":
    main()
