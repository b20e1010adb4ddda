#!/usr/bin/env python3
"""Run the full TLS mission N times in a row (default 20) and report how many passed: N/20.

The mission is the one `tests/test_security.py::test_mission_over_tls_with_user_password` runs:
3 robot processes, the recorder and the runner on this host, a peer mesh over TLS only, mutual
TLS (every process presents a certificate of the mission's CA), Zenoh user/password
authentication and a mission key; budget 20, epochs of 5 steps, 15 MCTS iterations. A run passes
when the mission exits 0 within the timeout, every robot is alive, no barrier timed out, nothing
was rejected, the recorder recorded, and the science (hotspot, metrics, detection times, dataset
digests) equals that of the same seed over plain TCP, run once first as the reference.

    python3 tools/tls_loop.py [--runs 20] [--seed 7] [--timeout 120] [--out DIR] [--json]
    python3 tools/tls_loop.py --autoconnect always     # Zenoh's default dial rule: the old failure

Prints one line per run and `TLS missions: N/20 passed`; exits 0 only if all passed. A run that
times out is killed with its whole process group, so nothing is left behind. Each run's stderr is
kept in DIR/run-K.err (DIR defaults to a fresh temporary directory, removed when all pass).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tools.certs import make_pki, tls_config, write_users  # noqa: E402

FLEET = ["--robots", "3", "--budget", "20", "--epoch-steps", "5", "--iterations", "15"]


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def mission(out: Path, extra: list[str], timeout: float) -> tuple[dict | None, str, float]:
    """One `hotspot run --json` in its own process group; (summary or None, stderr, seconds)."""
    cmd = [sys.executable, "-m", "agents.cli", "run", *FLEET, *extra, "--out", str(out), "--json"]
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                         cwd=ROOT, start_new_session=True)
    try:
        stdout, stderr = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        stdout, stderr = p.communicate()
        return None, stderr.decode(errors="replace") + f"\n[tls_loop] killed after {timeout:.0f} s\n", timeout
    finally:
        try:  # the runner's children (recorder, robots) share its group: none may outlive a run
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    dt = time.monotonic() - t0
    if p.returncode != 0:
        return None, stderr.decode(errors="replace") + f"\n[tls_loop] exit {p.returncode}\n", dt
    return json.loads(stdout), stderr.decode(errors="replace"), dt


def science(s: dict) -> tuple:
    return (s["hotspot"], s["metrics"], s["detect_times"], [r["dataset_digest"] for r in s["robots"]])


def verdict(s: dict | None, ref: dict) -> str:
    if s is None:
        return "did not finish"
    if not all(r["alive"] for r in s["robots"]):
        return "robots lost: " + str([r["id"] for r in s["robots"] if not r["alive"]])
    c = s["comms"]
    if c["barrier_timeouts"]:
        return f"{c['barrier_timeouts']} barrier timeouts"
    if c["rejected"]:
        return f"rejected {c['rejected']}"
    if not (c.get("recorder") or {}).get("recorded"):
        return "the recorder recorded nothing"
    if science(s) != science(ref):
        return "science differs from the TCP reference"
    return ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="tls_loop.py", description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds per mission (default 120)")
    ap.add_argument("--out", default=None, help="keep every run here (default: a temporary directory)")
    ap.add_argument("--json", action="store_true", help="print one JSON document at the end")
    ap.add_argument("--autoconnect", choices=["default", "always"], default="default",
                    help="'always' writes Zenoh's own gossip dial rule into the config file (both peers of a "
                         "pair dial each other), which overrides the project's 'greater-zid': the old failure")
    a = ap.parse_args(argv)
    if a.runs < 1 or a.timeout <= 0:
        sys.stderr.write("tls_loop.py: error: --runs and --timeout must be positive\n")
        return 2
    tmp = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="tls-loop-"))
    tmp.mkdir(parents=True, exist_ok=True)
    pki = make_pki(tmp / "pki", {"node": []})
    node = pki["hosts"]["node"]
    cfg = tls_config(tmp / "zenoh-tls.json5", pki["ca"], node["cert"], node["key"], mtls=True,
                     usrpwd=("fleet", "s3cret"), users=write_users(tmp / "pki"))
    if a.autoconnect == "always":
        c = json.loads(Path(cfg).read_text())
        c["scouting"]["gossip"] = {"autoconnect_strategy": {"peer": {"to_router": "always", "to_peer": "always"}}}
        Path(cfg).write_text(json.dumps(c, indent=2))
    key = tmp / "mission.key"
    key.write_text(os.urandom(32).hex() + "\n")
    key.chmod(0o600)
    seed = ["--seed", str(a.seed)]
    ref, err, dt = mission(tmp / "reference", seed, a.timeout)
    if ref is None:
        sys.stderr.write(f"tls_loop.py: the TCP reference mission failed:\n{err[-2000:]}\n")
        return 1
    print(f"reference (plain TCP): {dt:.1f} s", flush=True)
    results = []
    for k in range(1, a.runs + 1):
        s, err, dt = mission(tmp / f"run-{k}", [*seed, "--zenoh-config", cfg, "--listen",
                                                f"tls/127.0.0.1:{free_port()}", "--key-file", str(key)], a.timeout)
        (tmp / f"run-{k}.err").write_text(err)
        why = verdict(s, ref)
        results.append({"run": k, "ok": not why, "seconds": round(dt, 1), "why": why or None})
        print(f"run {k:2d}/{a.runs}: {'ok' if not why else 'FAIL: ' + why} ({dt:.1f} s)", flush=True)
    passed = sum(r["ok"] for r in results)
    print(f"TLS missions: {passed}/{a.runs} passed", flush=True)
    if a.json:
        print(json.dumps({"passed": passed, "runs": a.runs, "results": results, "dir": str(tmp)}))
    if passed == a.runs and not a.out:
        shutil.rmtree(tmp, ignore_errors=True)
    elif passed != a.runs:
        print(f"logs in {tmp}", file=sys.stderr)
    return 0 if passed == a.runs else 1


if __name__ == "__main__":
    sys.exit(main())
