"""`hotspot experiment NAME`: reproduce a table of the paper over many trials; `experiment show`."""

from __future__ import annotations

from agents.cli.args import BadInput, add_rollout_flags, method_list, parse_starts
from agents.plan.config import ConfigError
from agents.plan.options import ExperimentOptions

OUT = "dir"


def add_parser(sub, command) -> None:
    ex = command(sub, "experiment", help="reproduce a table of the paper over many trials")
    ex.add_argument("name", help="table1 | table2 | table3 | table4 | table5 | table6 | partitions | faults | bandwidth, "
                                 "or show FILE.json (print a result file's tables)")
    ex.add_argument("file", nargs="?", default=None, help="with show: the experiment's JSON (its --json or result.json)")
    ex.add_argument("--trials", type=int, default=None, help="trials per method (default: the table's)")
    ex.add_argument("--methods", type=method_list, default=None,
                    help="only these methods (or fault conditions), comma-separated, e.g. 'dropout 0.3,burst'")
    ex.add_argument("--jobs", type=int, default=1, help="parallel in-process trials (default 1)")
    ex.add_argument("--fields", default=None, metavar="FAMILY:A-B",
                    help="unseen random fields, one per trial: trial i on FAMILY:(A+i), e.g. gp:0-19 or bumps:0-9")
    ex.add_argument("--resume", action="store_true", help="run only the trials missing from --out's trials.jsonl")
    ex.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                    help="run the trials on a Dask distributed cluster (pip install 'hotspot-swarm[cluster]')")
    ex.add_argument("--seed", type=int, default=0, help="trial i's seed is SEED + i (default 0)")
    ex.add_argument("--field", default=None, help="one field for every trial (default: the table's)")
    ex.add_argument("--budget", type=int, default=None, help="time budget of every trial (default: the table's)")
    ex.add_argument("--epoch-steps", type=int, default=None, help="steps between surfacings (default: the table's)")
    ex.add_argument("--in-process", action="store_true", help="fleet tables: robots in one process (no Zenoh)")
    add_rollout_flags(ex, None, None)
    ex.add_argument("--kernel", default=None, metavar="K[,K...]",
                    help="the GP's kernel for TrueGP, AdaptGP and OptGP: se (the paper's), matern32 or matern52 "
                         "(product Matern; docs/science.md); a comma-separated list runs every method under each "
                         "kernel, paired, as METHOD (KERNEL) (default: the configuration's)")
    ex.add_argument("--starts", type=parse_starts, default=None,
                    help="fleet tables: start positions 'lon,lat;lon,lat;...' (default: the table's)")
    ex.add_argument("--json", action="store_true", help="print the result as one JSON document and nothing else")
    ex.add_argument("--out", default=None, help="directory for trials.jsonl, the result and the curves")


def main(a) -> int:
    if a.name == "show":
        from agents.results.results_tables import show_main

        return show_main(a.file)
    if a.file is not None:
        raise BadInput(f"experiment {a.name} takes no file argument (only `experiment show FILE.json` does)")
    from agents.experiments.experiments import experiment_main

    for flag, v in (("--budget", a.budget), ("--epoch-steps", a.epoch_steps), ("--trials", a.trials)):
        if v is not None and v < 1:  # 0 must not mean "the table's default"
            raise ConfigError(f"{flag} must be >= 1, got {v}")
    return experiment_main(ExperimentOptions(
        name=a.name, trials=a.trials, methods=a.methods, jobs=a.jobs, fields=a.fields, resume=a.resume,
        scheduler=a.scheduler, seed=a.seed, field=a.field, budget=a.budget, epoch_steps=a.epoch_steps,
        in_process=a.in_process, rollout_horizon=a.rollout_horizon, rollout_boundary=a.rollout_boundary,
        kernel=a.kernel, starts=a.starts, json=a.json, out=a.out))
