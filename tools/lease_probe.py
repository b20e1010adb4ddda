#!/usr/bin/env python3
"""Probe what Zenoh itself does when a host's link is cut and restored (root; investigation
tool, not a test; docs/notes/fleet-across-hosts.md records what it showed).

Host a: a listener L on tcp/0.0.0.0:7447 (the mission runner's role) and a peer P1 connected to
it. Host b: a peer P2 connected to L at a's address (a robot on another machine). P1 and P2 know
each other only by gossip. P2 publishes a counter every 0.1 s, and holds a liveliness token;
L and P1 print when they receive from P2 and when its token goes and comes back. b's link is
cut for `--cut-for` seconds, then restored. Printed: per listener, the gap in P2's samples, when
the token was declared gone and back (seconds after the cut), and samples lost.

    python3 tools/lease_probe.py --cut-for 12 [--strategy greater-zid|always]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tools.netns import Lab  # noqa: E402

NODE = r"""
import json, sys, threading, time, zenoh
role, listen, connect, strategy = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("scouting/gossip/autoconnect_strategy", json.dumps({"peer": {"to_router": "always", "to_peer": strategy}}))
c.insert_json5("listen/endpoints", json.dumps([listen]))
if connect != "-":
    c.insert_json5("connect/endpoints", json.dumps([connect]))
s = zenoh.open(c)
def out(**kw):
    print(json.dumps(dict(role=role, at=time.time(), **kw)), flush=True)
if role == "P2":
    tok = s.liveliness().declare_token("probe/alive/P2")
    pub = s.declare_publisher("probe/n", congestion_control=zenoh.CongestionControl.DROP)
    out(ev="ready")
    n = 0
    while sys.stdin.readable():
        n += 1
        pub.put(str(n))
        time.sleep(0.1)  # the probe's publishing period
else:
    s.declare_subscriber("probe/n", lambda x: out(ev="n", n=int(x.payload.to_bytes())))
    s.liveliness().declare_subscriber("probe/alive/**", lambda x: out(ev="token", kind=str(x.kind)), history=True)
    out(ev="ready")
    sys.stdin.read()
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="lease_probe.py")
    ap.add_argument("--cut-for", type=float, default=12.0)
    ap.add_argument("--strategy", choices=["greater-zid", "always"], default="greater-zid")
    ap.add_argument("--after", type=float, default=20.0, help="seconds to watch after the restore")
    a = ap.parse_args(argv)
    events: list[dict] = []
    lock = threading.Lock()

    def reader(p):
        for line in p.stdout:
            try:
                with lock:
                    events.append(json.loads(line))
            except ValueError:
                pass

    with Lab(["a", "b"]) as lab:
        ep = f"tcp/{lab.addr('a')}:7447"
        specs = [("a", "L", "tcp/0.0.0.0:7447", "-"), ("a", "P1", "tcp/0.0.0.0:0", "tcp/127.0.0.1:7447"),
                 ("b", "P2", "tcp/0.0.0.0:0", ep)]
        procs = []
        for host, role, listen, connect in specs:
            p = lab.popen(host, [sys.executable, "-c", NODE, role, listen, connect, a.strategy],
                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            threading.Thread(target=reader, args=(p,), daemon=True).start()
            procs.append(p)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            with lock:
                heard = {e["role"] for e in events if e["ev"] == "n"}
            if heard >= {"L", "P1"}:
                break
            time.sleep(0.1)  # polling for both listeners to hear P2 before the cut
        else:
            raise SystemExit("P2 was never heard by both L and P1")
        time.sleep(1.0)
        cut = time.time()
        lab.cut("b")
        time.sleep(a.cut_for)  # the experiment's parameter
        restored = time.time()
        lab.restore("b")
        time.sleep(a.after)  # watch what comes back
        for p in procs:
            p.stdin.close()
            p.kill()
    report = {"cut_for_s": a.cut_for, "strategy": a.strategy}
    for role in ("L", "P1"):
        ns = [(e["at"], e["n"]) for e in events if e["role"] == role and e["ev"] == "n"]
        before = [n for at, n in ns if at < cut]
        after = [(at, n) for at, n in ns if at > cut]
        toks = [(round(e["at"] - cut, 1), e["kind"]) for e in events if e["role"] == role and e["ev"] == "token"]
        first_back = next(((at, n) for at, n in after if at > restored), None)
        last_n = max(n for _, n in ns) if ns else 0
        got = {n for _, n in ns}
        report[role] = {
            "last_before_cut": max(before) if before else None,
            "heard_again_s_after_restore": round(first_back[0] - restored, 1) if first_back else None,
            "first_n_after_restore": first_back[1] if first_back else None,
            "samples_lost": len(set(range(min(got), last_n + 1)) - got) if got else None,
            "token_events_s_after_cut": toks[1:],  # the first is the history at start
        }
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
