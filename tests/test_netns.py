"""Hosts that are really apart: network namespaces on this machine (tools/netns.py).

The harness itself (isolation, cuts, cleanup after success, failure, SIGTERM and SIGKILL), then
missions across namespaces, each compared with the same mission run on one host (loopback):
- the README's "A fleet across machines" commands as written (a peer mesh over two hosts: the
  runner, the recorder and robots 0, 1 on A; robots 2, 3 on B), over plain TCP and over TLS with
  per-host certificates whose subjectAltNames carry the namespaces' addresses;
- a router topology: `hotspot router` in a namespace of its own at the center of a star, the
  runner (with the recorder) and each robot in a namespace of its own whose only route is to the
  router, every process a Zenoh client.
- real link cuts in the two-host layout: a cut longer than Zenoh's lease, then restored (the
  halves reconcile: nothing lost, one dataset, exit 0), and a host cut for good (its robots
  lost as unreachable, the others finish, exit 1).

Skipped with a reason when not root; as root (CI), a lab that cannot be built fails the test.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import hotspot_cmd
from tools.certs import tls_config, write_users
from tools import netns, random_cuts
from tools.netns import Lab

pytestmark = pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root (CI runs as root)")

MISSION = ["--robots", "4", "--budget", "30", "--epoch-steps", "5", "--seed", "11"]
WAIT_S = 180.0  # upper bound on a mission that takes ~15 s here; never a sleep
PORT = 7447
ROOT = Path(__file__).resolve().parents[1]

# a TCP connect from inside a host: prints ok, or the errno name
PROBE = ("import errno, socket, sys\ns = socket.socket(); s.settimeout(float(sys.argv[3]))\n"
         "try:\n    s.connect((sys.argv[1], int(sys.argv[2]))); print('ok')\n"
         "except socket.timeout:\n    print('timeout')\n"
         "except OSError as e:\n    print(errno.errorcode.get(e.errno, str(e)))\n")
SERVER = ("import socket\ns = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)\n"
          "s.bind(('0.0.0.0', 9000)); s.listen(64); print('ready', flush=True)\n"
          "while True:\n    c, _ = s.accept(); c.close()\n")


def probe(lab: Lab, host: str, addr: str, port: int = 9000, timeout: float = 1.0) -> str:
    p = lab.run(host, [sys.executable, "-c", PROBE, addr, str(port), str(timeout)], text=True)
    assert p.returncode == 0, p.stderr
    return p.stdout.strip()


def serve(lab: Lab, hosts) -> None:
    for h in hosts:
        p = lab.popen(h, [sys.executable, "-c", SERVER], stdout=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "ready"


def our_namespaces() -> set[str]:
    return {ns for ns in netns._namespaces() if netns.NS_RE.match(ns)}


def root_links() -> set[str]:
    out = subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True, check=True).stdout
    return {line.split(":")[1].strip().split("@")[0] for line in out.splitlines()}


# ---------------------------------------------------------------------------- the harness

def test_bridge_hosts_reach_each_other_only_and_a_cut_loses_packets():
    links_before = root_links()
    with Lab(["a", "b", "c"]) as lab:
        assert [lab.addr(h) for h in "abc"] == ["10.77.0.1", "10.77.0.2", "10.77.0.3"]
        assert root_links() == links_before  # the machine's own namespace holds no end of any link
        serve(lab, "abc")
        assert probe(lab, "a", lab.addr("b")) == "ok" and probe(lab, "c", lab.addr("a")) == "ok"
        # nothing outside the lab: no default route, the machine's addresses unreachable
        routes = lab.run("a", ["ip", "-4", "route"], text=True).stdout.split("\n")
        assert [r for r in routes if r.strip()] == [r for r in routes if r.startswith("10.77.0.0/24")]
        assert probe(lab, "a", "192.0.2.2") == "ENETUNREACH"
        lab.cut("b")
        assert probe(lab, "a", lab.addr("b")) == "timeout"  # lost, not refused: a real cut
        assert probe(lab, "b", lab.addr("c")) == "timeout"
        assert probe(lab, "a", lab.addr("c")) == "ok"
        lab.restore("b")
        assert probe(lab, "a", lab.addr("b"), timeout=5) == "ok"
        names = {lab.ns(h) for h in "abc"} | {lab.ns("hub")}
        assert names <= our_namespaces()
    assert not names & our_namespaces()
    assert not (netns.STATE_DIR / f"{lab.name}.json").exists()


def test_star_leaves_reach_the_center_and_never_each_other():
    with Lab(["center", "a", "b"], topology="star", center="center") as lab:
        serve(lab, ["center", "a", "b"])
        assert lab.addr("center") == netns.SERVICE_ADDR
        assert probe(lab, "a", lab.addr("center")) == "ok" and probe(lab, "b", lab.addr("center")) == "ok"
        assert probe(lab, "center", lab.addr("a")) == "ok"
        assert probe(lab, "a", lab.addr("b")) == "ENETUNREACH"
        assert probe(lab, "a", "10.77.2.1") == "ENETUNREACH"  # not even the center's side of b's link
        lab.cut("a")
        assert probe(lab, "a", lab.addr("center")) == "timeout" and probe(lab, "b", lab.addr("center")) == "ok"


HOLDER = """
import sys, time
sys.path.insert(0, {root!r})
from tools.netns import Lab
lab = Lab([{host!r}])
with lab:
    print(lab.name, flush=True)
    if {fail!r}:
        raise RuntimeError("a test that fails inside the lab")
    time.sleep(600)  # held until the test signals this process
"""


def _holder(host: str, fail: bool = False) -> tuple[subprocess.Popen, str]:
    root = str(Path(__file__).resolve().parents[1])
    p = subprocess.Popen([sys.executable, "-c", HOLDER.format(root=root, host=host, fail=fail)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    name = p.stdout.readline().strip()
    assert name, p.stderr.read()
    return p, name


def _lab_namespaces(name: str) -> set[str]:
    return {ns for ns in our_namespaces() if ns.startswith(f"{netns.PREFIX}{name}-")}


def test_cleanup_on_failure_on_sigterm_and_after_a_sigkill_and_live_labs_are_left_alone():
    failing, name_f = _holder("f", fail=True)
    assert failing.wait(60) == 1 and "a test that fails" in failing.stderr.read()
    assert not _lab_namespaces(name_f)  # the exception unwound through the context manager
    termed, name_t = _holder("t")
    killed, name_k = _holder("k")
    live, name_l = _holder("l")
    try:
        assert _lab_namespaces(name_t) and _lab_namespaces(name_k) and _lab_namespaces(name_l)
        termed.send_signal(signal.SIGTERM)
        assert termed.wait(60) == 128 + signal.SIGTERM
        assert not _lab_namespaces(name_t)
        killed.kill()
        killed.wait(60)
        assert _lab_namespaces(name_k), "a SIGKILLed creator cannot clean up: its lab stays until the next start"
        with Lab(["n"]) as lab:  # the next start removes the dead creator's lab, and only that
            assert not _lab_namespaces(name_k)
            assert not (netns.STATE_DIR / f"{name_k}.json").exists()
            assert _lab_namespaces(name_l) and _lab_namespaces(lab.name)
    finally:
        for p in (termed, killed, live):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                p.wait(60)
    assert not _lab_namespaces(name_l)


def test_the_cli_holds_a_lab_runs_in_it_and_rejects_bad_input():
    tool = [sys.executable, str(Path(netns.__file__))]
    bad = subprocess.run([*tool, "up", "2", "--topology", "ring"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    bad = subprocess.run([*tool, "up", "--hosts", "A,b"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "bad host name" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    up = subprocess.Popen([*tool, "up", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        hosts = [up.stdout.readline().split() for _ in range(2)]
        assert [h[0] for h in hosts] == ["h0", "h1"] and hosts[1][2] == "10.77.0.2", hosts
        lab = netns._lab_of(hosts[0][1])[0]
        run = subprocess.run([*tool, "run", "--lab", lab, "h1", "--", sys.executable, "-c", PROBE, "10.77.0.1",
                              "9", "1"], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0 and run.stdout.strip() == "ECONNREFUSED"  # reached h0; nothing listens on 9
        nohost = subprocess.run([*tool, "cut", "h7", "--lab", lab], capture_output=True, text=True, timeout=60)
        assert nohost.returncode == 2 and "no host 'h7'" in nohost.stderr
        down = subprocess.run([*tool, "down", lab], capture_output=True, text=True, timeout=60)
        assert down.returncode == 0, down.stderr
        assert up.wait(60) == 0 and not _lab_namespaces(lab)
    finally:
        if up.poll() is None:
            up.terminate()
            up.wait(60)


LISTENER = """
import sys, zenoh
from comms.session import open_session
s = open_session([sys.argv[2]], None, sys.argv[1])
print("ready", flush=True)
sys.stdin.read()  # until the test closes our stdin
s.close()
"""
DIALER = """
import sys, zenoh
from comms.session import make_config
c = make_config(None, [sys.argv[2]], sys.argv[1])
c.insert_json5("connect/timeout_ms", "3000")
c.insert_json5("connect/exit_on_failure", "true")
try:
    zenoh.open(c).close()
    print("ok")
except Exception as e:
    print("refused", str(e).splitlines()[0][:200])
"""


def test_certificates_carry_the_namespaces_addresses(tmp_path):
    """A TLS dial from host b to host a's address succeeds with the lab's certificate for a (its
    subjectAltName lists 10.77.0.1) and fails with one for loopback only: Zenoh checks the name."""
    from tools.certs import make_ca, make_cert

    with Lab(["a", "b"]) as lab:
        pki = lab.certs(tmp_path / "pki")
        assert set(pki["hosts"]["a"]["ips"]) == {"10.77.0.1", "127.0.0.1", "::1"}
        ca = make_ca(tmp_path / "ca2")
        local = make_cert(tmp_path / "ca2", ca, "loopback-only")
        b_cfg = tls_config(tmp_path / "b.json5", pki["ca"], pki["hosts"]["b"]["cert"], pki["hosts"]["b"]["key"])
        b_cfg2 = tls_config(tmp_path / "b2.json5", ca["cert"], local["cert"], local["key"])
        results = []
        for a_cert, b_file in ((pki["hosts"]["a"], b_cfg), (local, b_cfg2)):
            root = pki["ca"] if b_file == b_cfg else ca["cert"]
            a_cfg = tls_config(tmp_path / "a.json5", root, a_cert["cert"], a_cert["key"])
            ep = f"tls/0.0.0.0:{PORT}"
            srv = lab.popen("a", [sys.executable, "-c", LISTENER, a_cfg, ep], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
            assert srv.stdout.readline().strip() == "ready"
            out = lab.run("b", [sys.executable, "-c", DIALER, b_file, f"tls/{lab.addr('a')}:{PORT}"], text=True)
            srv.stdin.close()
            assert srv.wait(30) == 0
            results.append(out.stdout.strip())
    assert results[0] == "ok", results
    assert results[1].startswith("refused"), results


# ---------------------------------------------------------------------------- missions

def science(s: dict) -> tuple:
    return (s["hotspot"], s["metrics"], s["detect_times"], [r["dataset_digest"] for r in s["robots"]])


@pytest.fixture(scope="module")
def one_host(tmp_path_factory):
    """The reference: the same mission, every process on this host over loopback."""
    out = tmp_path_factory.mktemp("onehost") / "m"
    p = subprocess.Popen(hotspot_cmd("run", *MISSION, "--out", str(out), "--json"), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, start_new_session=True)
    try:
        stdout, stderr = p.communicate(timeout=WAIT_S)
    finally:
        try:
            os.killpg(p.pid, signal.SIGKILL)  # the recorder and robots never outlive a failed run
        except ProcessLookupError:
            pass
    assert p.wait() == 0, stderr.decode()[-3000:]
    return json.loads(stdout)


class Proc:
    """A process in a lab host whose stderr is read in the background (lines, and a wait for one)."""

    def __init__(self, lab: Lab, host: str, argv, cwd=None):
        # started in a host's own directory: import this checkout, not whatever is installed
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.p = lab.popen(host, argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        self.lines: list[str] = []
        self.cond = threading.Condition()
        self.t = threading.Thread(target=self._read, daemon=True)
        self.t.start()

    def _read(self):
        for raw in self.p.stderr:
            with self.cond:
                self.lines.append(raw.decode(errors="replace"))
                self.cond.notify_all()
        with self.cond:
            self.lines.append("")  # EOF marker
            self.cond.notify_all()

    def wait_line(self, text: str, timeout=60.0) -> None:
        deadline = time.monotonic() + timeout
        with self.cond:
            while not any(text in line for line in self.lines):
                left = deadline - time.monotonic()
                assert left > 0 and (not self.lines or self.lines[-1] != ""), \
                    f"no {text!r} within {timeout} s: {''.join(self.lines)[-2000:]}"
                self.cond.wait(left)

    def finish(self, timeout=WAIT_S) -> bytes:
        out = self.p.stdout.read()
        assert self.p.wait(timeout) == 0, "".join(self.lines)[-3000:]
        self.t.join(10)
        return out

    @property
    def err(self) -> str:
        return "".join(self.lines)


FLEET_JSON5 = """{ mode: "peer", scouting: { multicast: { enabled: false } },
  listen: { endpoints: ["tcp/0.0.0.0:0"] } }
"""


def _tls_files(lab: Lab, tmp: Path, hosts) -> dict[str, str]:
    """Per host: a TLS-only peer config with that host's certificate (mutual TLS, user/password)."""
    pki = lab.certs(tmp / "pki")
    users = write_users(tmp / "pki")
    return {h: tls_config(tmp / h / "fleet.json5", pki["ca"], pki["hosts"][h]["cert"], pki["hosts"][h]["key"],
                          listen=["tls/0.0.0.0:0"], usrpwd=("fleet", "s3cret"), users=users) for h in hosts}


@pytest.mark.parametrize("proto", ["tcp", "tls"])
def test_readme_two_machine_commands_across_two_namespaces(tmp_path, one_host, proto):
    """README "A fleet across machines", as written (cwd-relative files, default output dirs)."""
    with Lab(["a", "b"]) as lab:
        for h in "ab":
            (tmp_path / h).mkdir()
            (tmp_path / h / "fleet.json5").write_text(FLEET_JSON5)
        if proto == "tls":
            _tls_files(lab, tmp_path, "ab")
        run = Proc(lab, "a", hotspot_cmd("run", "--robots", "4", "--external", "2", "3", "--mission", "trial-1",
                                         "--listen", f"{proto}/0.0.0.0:{PORT}", "--zenoh-config", "fleet.json5",
                                         *MISSION[2:], "--json"), cwd=tmp_path / "a")
        run.wait_line("waiting for robot 3 to join")
        robots = [Proc(lab, "b", hotspot_cmd("robot", "--id", str(i), "--mission", "trial-1", "--connect",
                                             f"{proto}/{lab.addr('a')}:{PORT}", "--zenoh-config", "fleet.json5"),
                       cwd=tmp_path / "b") for i in (2, 3)]
        s = json.loads(run.finish())
        for r in robots:
            r.finish()
    assert science(s) == science(one_host)
    assert s["comms"]["barrier_timeouts"] == 0 and s["comms"]["rejected"] == {}
    assert all(r["alive"] for r in s["robots"]) and s["dataset"]["agree"]
    assert s["comms"]["recorder"]["recorded"] > 0
    a_runs, b_runs = tmp_path / "a" / "runs" / "trial-1", tmp_path / "b" / "runs" / "trial-1"
    assert sorted(f.name for f in b_runs.glob("*.mcap")) == ["robot-2.mcap", "robot-3.mcap"]  # written on B
    assert not (a_runs / "robot-2.mcap").exists()
    # "copy them next to A's for replay report"
    for f in b_runs.glob("*.mcap"):
        shutil.copy(f, a_runs / f.name)
    rep = subprocess.run(hotspot_cmd("replay", "report", str(a_runs), "--json", "--out", str(tmp_path / "rep")),
                         capture_output=True, timeout=WAIT_S)
    assert rep.returncode == 0, rep.stderr.decode()[-2000:]
    assert json.loads(rep.stdout)["metrics"] == s["metrics"]


CLIENT_JSON5 = '{ mode: "client", scouting: { multicast: { enabled: false } } }\n'


@pytest.mark.parametrize("proto", ["tcp", "tls"])
def test_router_topology_clients_in_namespaces_of_their_own(tmp_path, one_host, proto):
    """`hotspot router` at the center of a star; runner+recorder and each robot on a leaf.
    Over TLS: the router holds the only listening certificate, demands client certificates of
    the mission's CA (mutual TLS) and a user/password; every client presents its host's pair."""
    hosts = ["router", "base", "r0", "r1", "r2", "r3"]
    with Lab(hosts, topology="star", center="router") as lab:
        client = {h: tmp_path / "client.json5" for h in hosts}
        router_args = []
        if proto == "tcp":
            (tmp_path / "client.json5").write_text(CLIENT_JSON5)
        else:
            pki = lab.certs(tmp_path / "pki")
            users = write_users(tmp_path / "pki")
            cert = lambda h: (pki["hosts"][h]["cert"], pki["hosts"][h]["key"])  # noqa: E731
            router_args = ["--zenoh-config", tls_config(tmp_path / "router.json5", pki["ca"], *cert("router"),
                                                        mode="router", listen=(), users=users)]
            client = {h: Path(tls_config(tmp_path / f"client-{h}.json5", pki["ca"], *cert(h), mode="client",
                                         usrpwd=("fleet", "s3cret"))) for h in hosts}
        router = Proc(lab, "router", hotspot_cmd("router", "--listen", f"{proto}/0.0.0.0:{PORT}", *router_args))
        router.wait_line("listening on")
        ep = f"{proto}/{lab.addr('router')}:{PORT}"
        assert probe(lab, "r0", lab.addr("r1")) == "ENETUNREACH"  # no robot-to-robot route
        assert probe(lab, "r0", lab.addr("base")) == "ENETUNREACH"
        out = tmp_path / "out"
        run = Proc(lab, "base", hotspot_cmd("run", *MISSION, "--mission", "trial-2", "--external", "0", "1", "2",
                                            "3", "--connect", ep, "--zenoh-config", str(client["base"]),
                                            "--out", str(out), "--json"))
        run.wait_line("waiting for robot 3 to join")
        robots = [Proc(lab, f"r{i}", hotspot_cmd("robot", "--id", str(i), "--mission", "trial-2", "--connect",
                                                 ep, "--zenoh-config", str(client[f"r{i}"]),
                                                 "--out", str(out))) for i in range(4)]
        s = json.loads(run.finish())
        for r in robots:
            r.finish()
        router.p.send_signal(signal.SIGINT)
        router.finish(60)
    assert science(s) == science(one_host)
    assert s["comms"]["barrier_timeouts"] == 0 and s["comms"]["rejected"] == {}
    assert s["comms"]["recorder"]["recorded"] > 0 and s["dataset"]["agree"]
    assert "router: stopped" in router.err


# ---------------------------------------------------------------------------- real link cuts
# Zenoh's lease (10 s by default) shortened to 3 s to keep the tests short: longer than the
# barrier timeout (2 s), so a surfacing that meets the cut times out before the liveliness goes
# (a real partition, not a late delivery); a cut dialler retries every 0.25-0.5 s.
LEASE_MS = 3000
CUT_JSON5 = """{ mode: "peer", scouting: { multicast: { enabled: false } },
  listen: { endpoints: ["tcp/0.0.0.0:0"] },
  connect: { retry: { period_init_ms: 250, period_max_ms: 500 } },
  transport: { link: { tx: { lease: %d } } } }
""" % LEASE_MS
CUT_MISSION = ["--budget", "60", "--epoch-steps", "5", "--barrier-timeout", "2", "--seed", "11"]


def _wait_log(log: Path, rid: int, kind: str, pred, what: str, procs, timeout=WAIT_S) -> dict:
    """Wait until robot rid's log holds a `kind` record satisfying pred (polled: the log is a
    file on another host's disk); fail at once if a process of the mission ended meanwhile."""
    deadline = time.monotonic() + timeout
    while True:
        hit = next((r for r in random_cuts.records(log, rid, kind) if pred(r)), None)
        if hit is not None:
            return hit
        ended = [p for p in procs if p.p.poll() is not None]
        assert not ended and time.monotonic() < deadline, \
            f"robot {rid}'s log never showed {what}: " + "".join(ended[0].err if ended else procs[0].err)[-3000:]
        time.sleep(0.1)  # the poll period of a file another host writes


def _two_hosts(lab: Lab, tmp: Path, mission: str, extra=()):
    for h in "ab":
        (tmp / h).mkdir()
        (tmp / h / "fleet.json5").write_text(CUT_JSON5)
    run = Proc(lab, "a", hotspot_cmd("run", "--robots", "4", "--external", "2", "3", "--mission", mission,
                                     "--listen", f"tcp/0.0.0.0:{PORT}", "--zenoh-config", "fleet.json5",
                                     *CUT_MISSION, *extra, "--json"), cwd=tmp / "a")
    run.wait_line("waiting for robot 3 to join")
    robots = [Proc(lab, "b", hotspot_cmd("robot", "--id", str(i), "--mission", mission, "--connect",
                                         f"tcp/{lab.addr('a')}:{PORT}", "--zenoh-config", "fleet.json5"),
                   cwd=tmp / "b") for i in (2, 3)]
    return run, robots, tmp / "a" / "runs" / mission, tmp / "b" / "runs" / mission


def test_a_link_cut_longer_than_the_lease_then_restored_loses_nothing(tmp_path):
    """b's link is cut once robot 2 has stepped past surfacing 2 and restored once robot 0's
    protocol has seen b's liveliness lapse (the lease): both halves time out once and run apart,
    then reconcile once b is back: at the next surfacing, or, when the halves' surfacings are over
    by then (the mission's pace decides, not the test), in the reconciliation after the final
    surfacing. Nothing lost, one dataset, exit 0."""
    with Lab(["a", "b"]) as lab:
        # budget 120, MCTS at 2000 iterations: usually the mission outlasts the cut and the
        # reconnection, so that the mid-mission path is the one taken; either path must lose nothing
        run, robots, a_out, b_out = _two_hosts(lab, tmp_path, "cut-1", ["--budget", "120", "--iterations", "2000"])
        procs = [run, *robots]
        _wait_log(b_out / "robot-2.mcap", 2, "step", lambda r: r["t"] >= 11, "t = 11", procs)
        lab.cut("b")
        t_cut = time.monotonic()
        lapsed = _wait_log(a_out / "robot-0.mcap", 0, "surface",
                           lambda r: r["epoch"] and not {2, 3} & set(r["exchange"]["alive"]), "b's liveliness gone",
                           procs)
        lab.restore("b")
        cut_s = time.monotonic() - t_cut
        s = json.loads(run.finish())
        for r in robots:
            r.finish()
    # a real loss, not a late delivery: b's liveliness lapsed (its transports closed). The lease
    # runs from the last message heard, up to one keep-alive period (lease / 4) before the cut
    assert cut_s > LEASE_MS / 1000 * 3 / 4
    recon = [e for e in random_cuts.records(a_out / "robot-0.mcap", 0, "event") if e["kind"] == "reconcile"]
    surf = random_cuts.records(a_out / "robot-0.mcap", 0, "surface")
    final_sync = surf[-1]["exchange"].get("sync") or {}
    if recon:  # b was back before the final surfacing: taken back at a surfacing after the lapse
        assert set(recon[0]["detail"]["peers"]) <= {2, 3} and recon[0]["epoch"] > lapsed["epoch"], recon
        where = f"at surfacing {recon[0]['epoch']}"
    else:  # b came back after robot 0's final surfacing: the reconciliation after it took b back
        where = f"after the final surfacing (sync {final_sync})"
    assert final_sync.get("complete") and {2, 3} <= set(final_sync["peers"]), final_sync
    missed = [r["epoch"] for r in surf if r["epoch"] and not {2, 3} & set(r["exchange"]["heard"])]
    assert len(missed) >= 2  # b's robots missed at least two surfacings
    assert s["exit_code"] == 0 and s["complete"] and not s["degraded"] and s["lost"] == []
    assert s["comms"]["barrier_timeouts"] >= 2  # a robot on each side, at the cut, at least
    assert s["dataset"]["agree"] and s["dataset"]["size"] == 4 * 120
    assert len({r["dataset_digest"] for r in s["robots"]}) == 1 and all(r["alive"] for r in s["robots"])
    print(f"cut {cut_s:.1f} s (lease {LEASE_MS} ms), surfacings missed by b: {missed}, "
          f"barrier timeouts {s['comms']['barrier_timeouts']}, reconciled {where}")


def test_a_host_cut_for_good_is_lost_as_unreachable_and_the_others_finish(tmp_path):
    """b's link is cut once robot 2 has stepped past surfacing 3, never restored: a's robots
    finish without waiting for b (its liveliness is gone), the runner declares robots 2 and 3
    unreachable after the remote deadline, writes summary.json with the survivors' science and
    exits 1; b's robots finish alone and, never confirmed, exit 1."""
    with Lab(["a", "b"]) as lab:
        run, robots, a_out, b_out = _two_hosts(lab, tmp_path, "cut-2")
        procs = [run, *robots]
        _wait_log(b_out / "robot-2.mcap", 2, "step", lambda r: r["t"] >= 16, "t = 16", procs)
        lab.cut("b")
        t_cut = time.monotonic()
        out = run.p.stdout.read()
        assert run.p.wait(WAIT_S) == 1, run.err[-3000:]
        run_s = time.monotonic() - t_cut
        codes = [r.p.wait(WAIT_S) for r in robots]
        robots_s = time.monotonic() - t_cut
    s = json.loads(out)
    assert s["exit_code"] == 1 and s["degraded"]
    lost = {r["id"]: r for r in s["robots"] if not r["alive"]}
    assert sorted(lost) == [2, 3]
    for r in lost.values():
        assert r["lost_reason"] == "unreachable" and 15 <= r["lost_at"] < 60
    # the survivors agree: b's dead links' lingering closes no longer hold every Zenoh RX worker
    # of a's processes (agents/system/environment.py size_zenoh_runtime; docs/notes/link-cuts.md)
    assert s["dataset"]["by_origin"]["0"] == 60 and s["dataset"]["by_origin"]["1"] == 60
    assert s["dataset"]["agree"], s["dataset"]
    digests = {r["id"]: r["dataset_digest"] for r in s["robots"]}
    assert digests[0] == digests[1] and digests[0] is not None, digests
    assert s["metrics"] is not None and s["hotspot"] is not None
    assert "lost robot 2" in run.err and "unreachable" in run.err
    assert codes == [1, 1]
    assert all("did not confirm the report" in r.err for r in robots)
    print(f"survivors agree; runner exit 1 {run_s:.1f} s after the cut "
          f"(deadlines {s['deadlines']}); "
          f"b's robots exit 1 {robots_s:.1f} s after it; lost at {[r['lost_at'] for r in lost.values()]}")


# ---------------------------------------------------------------------------- cuts at random moments
#: seeded schedules (tools/random_cuts.py), cuts longer than the lease (real partitions): one
#: between surfacings, one near the end that outlasts the mission (reconciled after the final
#: surfacing), one in the final surfacing, one while the robots reconcile and report, and one in
#: the join (b's robots cut 1 s after their launch, while they fetch the configuration and mesh:
#: absorbed since every listener is given to Zenoh as the host's addresses, comms/session.py
#: concrete_listen; the benchmark, benchmarks/random_cuts.py, draws join cuts every run)
CUT_SCHEDULES = [("epochs", 4), ("epochs", 11), ("final", 6), ("reports", 7), ("join", 7)]


@pytest.mark.parametrize("phase, seed", CUT_SCHEDULES, ids=[f"{p}-{k}" for p, k in CUT_SCHEDULES])
def test_a_cut_at_a_random_moment_of_any_phase_is_absorbed(tmp_path, phase, seed):
    """A seeded cut of 1 to 20 s, within the remote deadline, so each must end as if nothing
    had happened to the data: exit 0, nobody lost, one digest, every robot holding every
    sample."""
    s = random_cuts.draw(seed, phase=phase)
    # a start deadline of 40 s (above every cut drawn here): a join that fails, fails sooner
    o = random_cuts.run(s, tmp_path, extra=["--start-timeout", "40"])
    print(f"{s}: {o}")
    assert o["cut"], f"{s}: the mission ended before the moment of the cut"
    assert o["predicted"] == "absorbed", o
    lines = [o["run_line"], *o["robot_lines"]]
    assert not any("internal error" in line for line in lines), lines
    assert random_cuts.check(o) == [], (str(s), o)
