"""Fingerprints of a fixed list of missions: what a change to the lifecycle must leave unchanged.

    python tools/fingerprint.py --check        # run every mission, compare with the expected file
    python tools/fingerprint.py --write        # run them and rewrite tools/fingerprint-expected.json
    python tools/fingerprint.py --check --only inproc-4-mcts-true-faults

Each mission (`MISSIONS`) is run with `hotspot run --json --mission fp-NAME --out DIR`, in process
or as processes, and gives four digests (SHA-256 of canonical JSON, keys sorted):

- ``science``: summary.json's `hotspot`, `metrics` and `detect_times`;
- ``datasets``: every robot's `dataset_digest` (and `samples_taken`, `dataset_size`), by id;
- ``recordings``: the content of every MCAP file of the output (mission.mcap and every
  robot-<id>[.inc<k>].mcap): per file, per topic, the messages' payloads (schema name and the
  decoded JSON) in the order the file holds them; plus one digest per file and topic, so that a
  difference names the file and the topic;
- ``lifecycle``: who was lost and why (`lost`: who, reason), restarts and crashes, `complete`,
  `degraded` and the exit code.

What the recording digest leaves out, and why (every item is run-specific, not the mission's):
- MCAP log and publish times, sequence numbers, channel ids and the file's own metadata
  (wall-clock and writer order);
- JSON keys named ``timestamp`` (foxglove messages: Grid, LocationFix, SceneUpdate carry the
  wall-clock time of publication), keys ending in ``_ns`` (`arrive_ns`, `delivered_ns`,
  `done_ns` of a surfacing's exchange: wall-clock nanoseconds), ``pid`` (a report's process id),
  ``timing`` (a report's CPU and wall seconds), ``wall_s``, ``host`` and ``hostname``;
- the mission name is fixed (`fp-NAME`), so keys and envelopes are comparable run to run;
- the order of messages on a topic that several processes publish into one file, which is the
  order they happened to arrive in: `/mission/event` (liveliness seen by the recorder or the
  in-memory network) and `/robot/<id>/rx/...` (a robot's received envelopes, from several
  senders) are digested as sorted lists. Every other topic has one publisher and keeps its order;
- the `crash` event envelope a robot publishes as it kills itself (a planned crash): whether it
  leaves the process before its own SIGKILL is a race, so it is left out wherever it appears;
- in the log of an incarnation that crashed (`robot-<id>.inc<k>.mcap`), envelopes it received
  from peers already past its last step (mission time above it): peers run ahead between
  surfacings, and which of their messages reach it before its SIGKILL is a race;
- a report republished before the runner confirmed it (the same envelope again, identical once
  the items above are dropped): consecutive duplicates on a `report/<id>` topic count once.

Exit: 0 every digest matches, 1 a difference (each one named on stderr), 2 bad arguments.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXPECTED = Path(__file__).resolve().parent / "fingerprint-expected.json"

#: small budgets: the whole list runs in a few minutes on 2 cores
FLEET = ["--budget", "20", "--epoch-steps", "5", "--iterations", "10", "--grid", "30"]
SINGLE = ["--budget", "15", "--iterations", "10", "--grid", "30"]
#: mid-mission faults only: nothing at the join or the final surfacing
FAULTS_TOML = """\
dropout = 0.2
[[partitions]]
groups = [[0, 1], [2, 3]]
epochs = [1, 2]
[delay]
k = 1
p = 0.2
"""
CRASH_TOML = FAULTS_TOML + """\
[crash]
"2" = 7
[restart]
"2" = 12
"""

#: name -> (in process?, arguments, faults file text or None)
MISSIONS: dict[str, tuple[bool, list[str], str | None]] = {
    "inproc-1-mcts-true": (True, ["--robots", "1", "--planner", "mcts", "--gp", "true", "--seed", "0", *SINGLE], None),
    "inproc-1-bst-adapt": (True, ["--robots", "1", "--planner", "bst", "--gp", "adapt", "--seed", "3", *SINGLE], None),
    "inproc-4-mcts-true": (True, ["--robots", "4", "--planner", "mcts", "--gp", "true", "--seed", "1", *FLEET], None),
    "inproc-4-mcts-adapt-faults": (True, ["--robots", "4", "--planner", "mcts", "--gp", "adapt", "--seed", "2",
                                          *FLEET], FAULTS_TOML),
    "inproc-4-bst-true-crash": (True, ["--robots", "4", "--planner", "bst", "--gp", "true", "--seed", "4", *FLEET],
                                CRASH_TOML),
    "proc-1-mcts-adapt": (False, ["--robots", "1", "--planner", "mcts", "--gp", "adapt", "--seed", "0", *SINGLE], None),
    "proc-4-mcts-true-faults": (False, ["--robots", "4", "--planner", "mcts", "--gp", "true", "--seed", "1", *FLEET],
                                FAULTS_TOML),
    "proc-4-bst-true-crash": (False, ["--robots", "4", "--planner", "bst", "--gp", "true", "--seed", "4", *FLEET],
                              CRASH_TOML),
}

#: JSON keys dropped everywhere in recorded payloads (module docstring)
DROP_KEYS = {"timestamp", "pid", "timing", "wall_s", "host", "hostname"}
#: topics published into one file by several processes: digested as sorted lists
UNORDERED = re.compile(r"^/mission/event$|^/robot/\d+/rx(/|$)")


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _clean(o):
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items() if k not in DROP_KEYS and not k.endswith("_ns")}
    if isinstance(o, list):
        return [_clean(v) for v in o]
    return o


def _payload(schema: str, data: bytes):
    from comms.codec import peek
    from comms.wire_binary import is_binary

    if is_binary(data):  # a binary envelope: its fields, cleaned like a JSON one's (a report's pid, timing)
        env = peek(data)
        return [schema, _clean(env) if env is not None else hashlib.sha256(data).hexdigest()]
    from logs.grid_pb import load

    obj = load(schema, data)  # JSON, or a protobuf foxglove.Grid in its JSON form
    if obj is None:  # neither: the bytes themselves
        return [schema, hashlib.sha256(data).hexdigest()]
    return [schema, _clean(obj)]


def _is_crash_event(p) -> bool:
    body = p[1].get("body") if isinstance(p[1], dict) else None
    return p[1].get("type") == "event" and isinstance(body, dict) and body.get("kind") == "crash"


def recording_digests(path: Path) -> dict[str, str]:
    """{topic: digest} of one MCAP file's content (module docstring for what is left out)."""
    from logs.reader import read_messages

    msgs = [(m.topic, _payload(m.schema_name, m.data)) for m in read_messages(path)]
    if re.search(r"\.inc\d+\.mcap$", path.name):  # an incarnation that crashed: see the module docstring
        last = max((p[1].get("t", 0) for t, p in msgs if t.endswith("/step") and isinstance(p[1], dict)), default=0)
        msgs = [(t, p) for t, p in msgs if not ("/rx" in t and isinstance(p[1], dict) and p[1].get("t", 0) > last)]
    topics: dict[str, list] = {}
    for topic, p in msgs:
        seq = topics.setdefault(topic, [])
        if "/report/" in topic and seq and seq[-1] == p:
            continue  # a republished report
        if _is_crash_event(p):
            continue  # it races the robot's own SIGKILL
        seq.append(p)
    out = {}
    for topic, seq in sorted(topics.items()):
        if UNORDERED.search(topic):
            seq = sorted(seq, key=_digest)
        out[topic] = _digest(seq)
    return out


def run_one(name: str, workdir: Path) -> dict:
    """Run mission `name` into workdir/name; returns its fingerprint."""
    in_process, args, faults = MISSIONS[name]
    out = workdir / name
    cmd = [sys.executable, "-m", "agents.cli", "run", *args, "--mission", f"fp-{name}",
           "--out", str(out), "--json"]
    if in_process:
        cmd.append("--in-process")
    if faults is not None:
        ff = workdir / f"{name}.faults.toml"
        ff.write_text(faults)
        cmd += ["--faults", str(ff)]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    try:
        s = json.loads(p.stdout)
    except ValueError:
        tail = p.stderr.strip().splitlines()[-3:]
        return {"error": f"exit {p.returncode}, no JSON on stdout: {' | '.join(tail)}"}
    robots = {str(r["id"]): {k: r.get(k) for k in ("dataset_digest", "samples_taken", "dataset_size")}
              for r in s["robots"]}
    lifecycle = {"exit_code": p.returncode, "complete": s.get("complete"), "degraded": s.get("degraded"),
                 "lost": sorted([x.get("who"), x.get("reason")] for x in s.get("lost") or []),
                 "crashed": {str(r["id"]): [r.get("crashed_at"), r.get("restarted_at")]
                             for r in s["robots"] if "crashed_at" in r}}
    recs = {}
    for f in sorted(out.glob("*.mcap")):
        for topic, d in recording_digests(f).items():
            recs[f"{f.name}:{topic}"] = d
    return {"science": _digest({k: s.get(k) for k in ("hotspot", "metrics", "detect_times")}),
            "hotspot": s.get("hotspot"),
            "datasets": _digest(robots), "dataset_digests": sorted({r["dataset_digest"] for r in robots.values()}),
            "lifecycle": lifecycle,
            "recordings": _digest(recs), "recording_topics": recs}


def compare(name: str, want: dict, got: dict) -> list[str]:
    """The differences between two fingerprints of mission `name`, one line each."""
    if "error" in got:
        return [f"{name}: did not run: {got['error']}"]
    diffs = []
    for key in ("science", "datasets", "lifecycle", "recordings"):
        if want.get(key) == got.get(key):
            continue
        if key == "science":
            diffs.append(f"{name}: science differs (hotspot {want.get('hotspot')} -> {got.get('hotspot')})")
        elif key == "datasets":
            diffs.append(f"{name}: datasets differ ({want.get('dataset_digests')} -> {got.get('dataset_digests')})")
        elif key == "lifecycle":
            diffs.append(f"{name}: lifecycle differs ({want.get('lifecycle')} -> {got.get('lifecycle')})")
        else:
            a, b = want.get("recording_topics", {}), got.get("recording_topics", {})
            names = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            diffs.append(f"{name}: recordings differ in {len(names)} file:topic(s): {', '.join(names[:8])}"
                         + (" ..." if len(names) > 8 else ""))
    return diffs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="compare with the expected file; exit 1 on a difference")
    mode.add_argument("--write", action="store_true", help="rewrite the expected file")
    ap.add_argument("--only", nargs="+", metavar="NAME", help=f"missions to run (default all: {', '.join(MISSIONS)})")
    ap.add_argument("--expected", type=Path, default=EXPECTED, help="the expected file (default %(default)s)")
    ap.add_argument("--keep", type=Path, help="run into this directory and keep it (default a temporary one)")
    a = ap.parse_args(argv)
    names = a.only or list(MISSIONS)
    bad = [n for n in names if n not in MISSIONS]
    if bad:
        sys.stderr.write(f"fingerprint: unknown mission(s) {', '.join(bad)}; known: {', '.join(MISSIONS)}\n")
        return 2
    want = {}
    if a.check or a.only:
        try:
            want = json.loads(a.expected.read_text())["missions"]
        except (OSError, ValueError, KeyError) as e:
            if a.check:
                sys.stderr.write(f"fingerprint: cannot read {a.expected}: {e}\n")
                return 2
    tmp = None
    if a.keep:
        a.keep.mkdir(parents=True, exist_ok=True)
        work = a.keep
    else:
        tmp = tempfile.TemporaryDirectory(prefix="fingerprint-")
        work = Path(tmp.name)
    got, diffs = {}, []
    try:
        for n in names:
            t0 = time.perf_counter()
            got[n] = run_one(n, work)
            d = compare(n, want[n], got[n]) if a.check and n in want else []
            if a.check and n not in want:
                d = [f"{n}: not in {a.expected}"]
            diffs += d
            sys.stderr.write(f"  {n}: {'DIFFERS' if d else 'ok' if a.check else 'done'} "
                             f"({time.perf_counter() - t0:.0f} s)\n")
    finally:
        if tmp is not None:
            tmp.cleanup()
    if a.write:
        errors = [f"{n}: {g['error']}" for n, g in got.items() if "error" in g]
        if errors:
            sys.stderr.write("fingerprint: not written, missions failed:\n  " + "\n  ".join(errors) + "\n")
            return 1
        doc = {"note": "tools/fingerprint.py --write; compare with --check", "missions": {**want, **got}}
        a.expected.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
        sys.stderr.write(f"wrote {a.expected}\n")
        return 0
    for d in diffs:
        sys.stderr.write(f"fingerprint: {d}\n")
    if not diffs:
        sys.stderr.write(f"fingerprint: {len(names)} mission(s) unchanged\n")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
