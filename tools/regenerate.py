"""Regenerate every committed result (docs/results-*.json and the figures) from the committed list.

    python tools/regenerate.py [--only NAME,...] [--jobs J | --scheduler tcp://HOST:PORT] [--entries K]
                               [--dry-run] [--check] [--list docs/results-commands.txt]
                               [--work runs/regenerate] [--dest .] [--fresh]

The list (docs/results-commands.txt) has one entry per result:

    == NAME: hotspot experiment table1 --trials 10 --seed 100 --jobs 2
       json: docs/results-NAME.json           (an experiment's default; "json: none" for none)
       figure: curves.png -> docs/img/table1-curves.png

A pairing across earlier entries' trials (tools/pair_trials.py) is an entry too; `@NAME` is the
output directory of the list's earlier entry NAME, the JSON is what the tool prints, and its
`json:` line is required:

    == paired-kernels-table2-pooled: pair_trials --kernel-study --ref se @kernels-table2-builtin ...
       json: docs/paired-kernels-table2-pooled.json

It runs again whenever an entry it reads runs.

Each entry's command runs with `--out WORK/NAME` (a `{out}` in the command is that directory,
for commands that write a file, e.g. `hotspot field show gp:0 --out {out}/field.png`), as
`python -m agents.cli ...` so the checkout's own code runs. Experiments run with
`--resume`: a killed regeneration, started again, reruns only the trials missing from each
experiment's trials.jsonl, and an entry whose outputs are installed with the same command is
skipped (WORK/state.json; `--fresh` forgets it). `--jobs J` replaces each experiment's `--jobs`;
`--scheduler ADDR` drops it and sends the trials to a Dask cluster (agents/experiments/cluster.py).
When an entry is done its JSON and figures are copied under `--dest` (the checkout by default).
`--entries K` runs up to K entries at once, in the list's order (a pairing waits for the entries
it reads), so that one entry's start-up and last trials overlap another's trials.

Progress: before each entry its estimated time (the wall time the committed JSON records, or 10 s)
and the time left for the whole list (the estimates, scaled by how the entries done so far
compared with theirs); the experiments' own per-trial lines go to stderr as they run. The one-
thread machine baseline (benchmarks/baseline.py) is measured before and after every entry (with
`--entries K > 1` at the start and the end only: an entry's would measure the others); at the
end, the total wall time and the baselines. `--check` compares each new JSON with the file
it replaces, ignoring the wall times it records (`wall_s` at any depth) and its provenance, and
exits 1 on a difference. `--dry-run` prints the plan and runs nothing. Exit 2 on a bad list or option, 1 when
an entry fails or differs.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from baseline import baseline_s  # noqa: E402  (benchmarks/baseline.py)

DEFAULT_ESTIMATE_S = 10.0


class ListError(ValueError):
    """A bad list or option: one line, exit 2."""


@dataclass
class Entry:
    name: str
    command: list[str]
    json: str | None
    figures: dict[str, str] = field(default_factory=dict)

    @property
    def experiment(self) -> bool:
        return self.command[:2] == ["hotspot", "experiment"]

    @property
    def pairing(self) -> bool:
        return self.command[0] == "pair_trials"

    @property
    def sources(self) -> list[str]:
        """The entries a pairing reads (its ``@NAME`` arguments, ``LABEL=@NAME`` included)."""
        return [r[1] for a in self.command[1:] if (r := _ref(a))] if self.pairing else []

    def argv(self, out: Path, jobs: int | None, scheduler: str | None) -> list[str]:
        """The command to run: the checkout's CLI, --out, --resume, --jobs/--scheduler as asked;
        for a pairing, tools/pair_trials.py with each ``@NAME`` the directory of that entry."""
        if self.pairing:
            work = out.parent
            return [sys.executable, str(ROOT / "tools" / "pair_trials.py")] + [
                f"{r[0]}{work / r[1]}" if (r := _ref(a)) else a for a in self.command[1:]]
        args = [a.replace("{out}", str(out)) for a in self.command[1:]]
        if "{out}" not in " ".join(self.command):
            if "--out" in args:
                raise ListError(f"{self.name}: the list gives --out; use {{out}} or leave it out")
            args += ["--out", str(out)]
        if self.experiment:
            if jobs is not None or scheduler:
                args = _drop(args, "--jobs")
            if jobs is not None:
                args += ["--jobs", str(jobs)]
            if scheduler:
                args += ["--scheduler", scheduler]
            if "--resume" not in args:
                args.append("--resume")
        return [sys.executable, "-m", "agents.cli"] + args


def _ref(arg: str) -> tuple[str, str] | None:
    """A pairing's ``@NAME`` or ``LABEL=@NAME`` as (what precedes NAME, NAME); None for any other argument."""
    head, sep, name = arg.partition("@")
    return (head, name) if sep and (not head or head.endswith("=")) else None


def _drop(args: list[str], flag: str) -> list[str]:
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
        elif a == flag:
            skip = True
        elif not a.startswith(flag + "="):
            out.append(a)
    return out


def parse_list(text: str, where: str = "list") -> list[Entry]:
    entries: list[Entry] = []
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("=="):
            name, sep, cmd = line[2:].partition(":")
            name = name.strip()
            if not sep or not name or not cmd.strip():
                raise ListError(f"{where} line {n}: expected '== NAME: COMMAND', got {raw!r}")
            argv = shlex.split(cmd)
            if argv[0] not in ("hotspot", "pair_trials"):
                raise ListError(f"{where} line {n}: {name}: a command starts with 'hotspot' or 'pair_trials', "
                                f"got {argv[0]!r}")
            if any(e.name == name for e in entries):
                raise ListError(f"{where} line {n}: {name} is listed twice")
            e = Entry(name, argv, None)
            unknown = [s for s in e.sources if s not in {x.name for x in entries}]
            if unknown:
                raise ListError(f"{where} line {n}: {name}: @{unknown[0]} is not an entry listed above it")
            e.json = f"docs/results-{name}.json" if e.experiment else None
            entries.append(e)
            continue
        if not entries:
            raise ListError(f"{where} line {n}: {raw!r} before any '== NAME: COMMAND' line")
        key, sep, val = line.partition(":")
        key, val = key.strip(), val.strip()
        if key == "json" and sep:
            entries[-1].json = None if val == "none" else val
        elif key == "figure" and "->" in val:
            src, _, dst = (s.strip() for s in val.partition("->"))
            entries[-1].figures[src] = dst
        else:
            raise ListError(f"{where} line {n}: expected 'json: PATH' or 'figure: FILE -> PATH', got {raw!r}")
    for e in entries:
        if e.pairing and not e.json:
            raise ListError(f"{where}: {e.name}: a pair_trials entry needs a 'json: PATH' line")
    return entries


def strip_walls(o):
    """The document without the wall times it records (any key 'wall_s', at any depth) and its
    provenance (where and with which library versions it ran: a result, run elsewhere, differs
    there and nowhere else)."""
    if isinstance(o, dict):
        return {k: strip_walls(v) for k, v in o.items() if k not in ("wall_s", "provenance")}
    if isinstance(o, list):
        return [strip_walls(v) for v in o]
    return o


def first_difference(a, b, path: str = "") -> str | None:
    """Where two JSON documents first differ (a dotted path), or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(a) + [k for k in b if k not in a]:
            if k not in a or k not in b:
                return f"{path}.{k} (only in {'the new' if k in a else 'the committed'} file)"
            d = first_difference(a[k], b[k], f"{path}.{k}")
            if d:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path} (length {len(a)} vs {len(b)})"
        return next((d for i, (x, y) in enumerate(zip(a, b)) if (d := first_difference(x, y, f"{path}[{i}]"))), None)
    return None if a == b else f"{path} ({a!r} vs {b!r})"


def estimate_s(e: Entry, dest: Path) -> float:
    if e.json:
        try:
            w = json.loads((dest / e.json).read_text()).get("wall_s")
            if isinstance(w, (int, float)) and w > 0:
                return float(w)
        except (OSError, ValueError):
            pass
    return DEFAULT_ESTIMATE_S


def fmt_s(s: float) -> str:
    return f"{s / 60:.1f} min" if s >= 120 else f"{s:.0f} s"


def log(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--list", default=str(ROOT / "docs" / "results-commands.txt"))
    ap.add_argument("--only", default=None, help="NAME,... of the list (default: every entry)")
    ap.add_argument("--jobs", type=int, default=None, help="replace each experiment's --jobs")
    ap.add_argument("--entries", type=int, default=1, metavar="K",
                    help="run up to K entries at once (a pairing waits for what it reads); with K > 1 the "
                         "baseline is measured at the start and the end only")
    ap.add_argument("--scheduler", default=None, help="tcp://HOST:PORT of a Dask scheduler")
    ap.add_argument("--work", default=str(ROOT / "runs" / "regenerate"), help="the experiments' directories")
    ap.add_argument("--dest", default=str(ROOT), help="where the list's json and figure paths point from")
    ap.add_argument("--dry-run", action="store_true")
    ap.add_argument("--check", action="store_true", help="exit 1 where a new JSON differs (wall times aside)")
    ap.add_argument("--fresh", action="store_true", help="forget the finished entries and the trials stored")
    a = ap.parse_args(argv)
    try:
        return run(a)
    except ListError as e:
        log(f"regenerate: error: {e}")
        return 2


def run(a) -> int:
    if a.jobs is not None and a.jobs < 1:
        raise ListError(f"--jobs must be >= 1, got {a.jobs}")
    if a.entries < 1:
        raise ListError(f"--entries must be >= 1, got {a.entries}")
    if a.jobs is not None and a.scheduler:
        raise ListError("--jobs and --scheduler together: the cluster decides how many trials run at once")
    try:
        entries = parse_list(Path(a.list).read_text(), a.list)
    except OSError as e:
        raise ListError(f"--list {a.list}: {e.strerror}") from None
    if a.only:
        names = [n.strip() for n in a.only.split(",") if n.strip()]
        unknown = [n for n in names if n not in {e.name for e in entries}]
        if unknown:
            raise ListError(f"--only: {unknown[0]!r} is not in {a.list} ({', '.join(e.name for e in entries)})")
        entries = [e for e in entries if e.name in names]
    work, dest = Path(a.work), Path(a.dest)
    state_file = work / "state.json"
    if a.fresh and work.exists() and not a.dry_run:
        shutil.rmtree(work)
    state = json.loads(state_file.read_text()) if state_file.exists() else {}
    plans, to_run = [], set()
    for e in entries:
        argv = e.argv(work / e.name, a.jobs, a.scheduler)
        done = (state.get(e.name) == _words(e, argv)[1:] and all((dest / p).exists() for p in _outputs(e))
                and not to_run & set(e.sources))  # a pairing reruns after any entry it reads
        if not done:
            to_run.add(e.name)
        plans.append((e, argv, done, estimate_s(e, dest)))
    todo = [p for p in plans if not p[2]]
    total_est = sum(p[3] for p in todo)
    log(f"regenerate: {len(plans)} entries, {len(todo)} to run ({len(plans) - len(todo)} done), "
        f"estimated {fmt_s(total_est)}" + (f", trials on {a.scheduler}" if a.scheduler else ""))
    if a.dry_run:
        for e, argv, done, est in plans:
            outs = ", ".join(_outputs(e)) or "-"
            print(f"{'done' if done else f'~{fmt_s(est)}':>9s}  {e.name}: {shlex.join(_words(e, argv))}  -> {outs}")
        return 0
    if not todo:
        return 0
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    b_start = baseline_s()
    baselines, failed, differ = [b_start], [], []
    spent_est = spent = 0.0
    pending = list(todo)
    running: dict[int, tuple] = {}  # pid -> (entry, argv, estimate, start, baseline, stdout file)
    started = 0
    while pending or running:
        active = {p[0].name for p in pending} | {r[0].name for r in running.values()}
        for plan in [p for p in pending if not active & set(p[0].sources)][:a.entries - len(running)]:
            e, argv, _, est = plan
            pending.remove(plan)
            started += 1
            left = (sum(p[3] for p in pending) + est) * (spent / spent_est if spent_est else 1.0)
            log(f"[{started}/{len(todo)}] {e.name} (~{fmt_s(est)}; ~{fmt_s(left)} left in all): "
                f"{shlex.join(_words(e, argv))}")
            missing = [n for n in e.sources if not (work / n / "trials.json").exists()]
            if missing:
                log(f"    {e.name}: no trials of {missing[0]} in {work / missing[0]}: regenerate it first "
                    f"(--only {missing[0]},{e.name})")
                failed.append(e.name)
                continue
            (work / e.name).mkdir(parents=True, exist_ok=True)
            b0 = baseline_s() if a.entries == 1 else None
            out = open(work / e.name / "results.json", "w") if e.pairing else subprocess.DEVNULL  # a pairing prints it
            proc = subprocess.Popen(argv, cwd=ROOT, stdout=out, env=dict(os.environ, PYTHONPATH=str(ROOT)))
            running[proc.pid] = (e, argv, est, time.perf_counter(), b0, out)
        if not running:
            continue
        pid, status = os.wait()  # the next entry to finish
        if pid not in running:
            continue
        e, argv, est, w0, b0, out = running.pop(pid)
        code = os.waitstatus_to_exitcode(status)
        if out is not subprocess.DEVNULL:
            out.close()
        wall = time.perf_counter() - w0
        b1 = baseline_s() if a.entries == 1 else None
        baselines += [b for b in (b0, b1) if b is not None]
        spent, spent_est = spent + wall / a.entries, spent_est + est
        status = _install(e, work / e.name, dest, a.check) if code == 0 else f"exited {code}"
        if status == "installed" or status.startswith("identical"):
            state[e.name] = _words(e, argv)[1:]
            state_file.write_text(json.dumps(state, indent=1) + "\n")
        elif status.startswith("DIFFERS"):
            differ.append(e.name)
        else:
            failed.append(e.name)
        log(f"    {e.name}: {status}; {wall:.1f} s wall" + (f", baseline {b0:.3f} s before, {b1:.3f} s after"
                                                            if b0 is not None else ""))
    total = time.perf_counter() - t0
    b_end = baseline_s()
    baselines.append(b_end)
    print(f"regenerate: {len(todo) - len(failed) - len(differ)} of {len(todo)} entries regenerated in "
          f"{fmt_s(total)} of wall ({total:.1f} s); baseline {b_start:.3f} s at the start, {b_end:.3f} s at the "
          f"end (median {statistics.median(baselines):.3f} s, {min(baselines):.3f}-{max(baselines):.3f} s)"
          + (f"; FAILED: {', '.join(failed)}" if failed else "") + (f"; DIFFER: {', '.join(differ)}" if differ else ""))
    return 1 if failed or differ else 0


def _words(e: Entry, argv: list[str]) -> list[str]:
    """The command as the list spells it (its program's name first), for the log and the state."""
    return ["pair_trials"] + argv[2:] if e.pairing else ["hotspot"] + argv[3:]


def _outputs(e: Entry) -> list[str]:
    return ([e.json] if e.json else []) + list(e.figures.values())


def _install(e: Entry, out: Path, dest: Path, check: bool) -> str:
    """Copy the entry's JSON and figures under dest; with check, compare the JSON first."""
    note = "installed"
    if e.json:
        src = out / "results.json"
        if not src.exists():
            return f"no {src}"
        new = json.loads(src.read_text())
        target = dest / e.json
        if check and target.exists():
            d = first_difference(strip_walls(new), strip_walls(json.loads(target.read_text())))
            if d:
                return f"DIFFERS from {e.json} at {d} (kept in {src})"
            note = "identical (wall times aside), installed"
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, target)
    for src_name, dst in e.figures.items():
        src = out / src_name if not Path(src_name).is_absolute() else Path(src_name)
        if not src.exists():
            return f"no figure {src}"
        (dest / dst).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dest / dst)
    return note


if __name__ == "__main__":
    sys.exit(main())
