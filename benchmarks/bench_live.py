"""What watching a mission live costs: the live server's share of a 4-robot mission's wall time.

    python benchmarks/bench_live.py [--robots 4] [--budget 130] [--runs 5] [--port 18765] [--json]
        [--tree NAME=DIR ...] [--variants off,live,viewer,viewer-raw] [--missions-only]
    python benchmarks/bench_live.py --feed-only [--json]
    python benchmarks/bench_live.py --per-process [--runs 5] [--variants live,viewer] [--json]

Whole missions (needs `hotspot run --live [HOST:]PORT`; skipped with a note until the runner has
the flag): ``--runs`` rounds, each running, in an order rotated every round (interleaved, so a
slow minute of a shared machine hits every variant alike),
  * ``off``:     `hotspot run` without --live;
  * ``live``:    `hotspot run --live 127.0.0.1:PORT`, nobody watching;
  * ``viewer``:  the same with one viewer: the Node client (tools/mcap-check/ws-client.mjs
                 --until-close) subscribed to every channel from the start to the end. It is
                 started, and has loaded its modules (0.4 s of CPU), before the mission starts,
                 then connects as soon as the server is up (``--wait-server``): a viewer is a
                 Foxglove app that is already open, not a program launched with the mission;
  * ``viewer-raw``: the same client with ``--no-decode``: it receives every message of every
                 channel over the WebSocket but does not decode them. The server's work is the
                 same as for ``viewer``; the client's own CPU is then the socket's, so on these
                 two shared cores the difference to ``viewer`` is the decoding a real viewer
                 (usually on another machine) does;
  * ``viewer-nice``: the decoding viewer at nice 19: it takes only the CPU the mission leaves
                 (as a viewer on another machine takes none of the mission's), so the difference
                 to ``off`` is the server's cost with a client subscribed to everything; its
                 messages received say whether it kept up (the SDK drops the oldest of a
                 client's 1,024 queued messages when it does not).
Reported: median wall time of each, the overhead of live and of live + viewer against off (s
and %), against the target max(5 %, 0.3 s), and the viewer's own CPU time (its user + sys,
from wait4), which is not the mission's cost but runs on the same cores. Beside the wall time,
the mission's CPU time (user + sys of `hotspot run` and every process it reaped: robots and
recorder, from wait4): on a shared machine the wall time moves by seconds with the neighbours'
load, the CPU time much less, so the CPU overhead is the sharper figure of what --live costs.
``--tree NAME=DIR`` (repeatable) runs the same variants from other source trees too (e.g. the
code before a change, unpacked with `git archive REV | tar -x -C DIR`), interleaved in the same
rounds, so a before/after comparison shares the machine's state; variants are then named
``NAME:off`` etc. The same-run baseline (benchmarks/baseline.py) is measured before and after.

Beside each median, the paired median: the median over rounds of (variant - off) of the same
round, which cancels a slow round's drift that hits both. The viewer's CPU is reported whole and
from the moment it had loaded its modules (what it spends during the mission).

``--per-process``: only where `--live` spends its CPU, per kind of process (runner, robots,
recorder, launcher, and the viewer with ``--variants live,viewer``; read from /proc while the
missions run), each variant against off.

The feed path (always measured; it is what a live mission adds to each robot and to the
runner, measured on real data of an in-process mission of the same size):
  * robot side, per step and per surfacing: `VizPublisher` puts (pose; surface summary and the
    posterior) on a Zenoh session, with no subscriber and with one subscribed;
  * runner side, per surfacing: `VizSubscriber` checks plus `LiveView` building the messages,
    with no client (channels without subscribers are skipped) and with the Node client.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
CLIENT = ROOT / "tools" / "mcap-check" / "ws-client.mjs"
TARGET_PCT, TARGET_S = 5.0, 0.3


def _bad(msg: str) -> None:
    sys.stderr.write(f"bench_live: error: {msg}\n")
    sys.exit(2)


def has_live_flag() -> bool:
    p = subprocess.run([sys.executable, "-m", "agents.cli", "run", "--help"], capture_output=True,
                       text=True, cwd=ROOT)
    return "--live" in p.stdout


def _cpu_s(pid: int) -> float | None:
    """user + sys of a running process so far (/proc/PID/stat), None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _proc_kind(pid: int, runner: int) -> str | None:
    """'runner', 'hotspot-robot', 'hotspot-record', 'hotspot-launch' (the kernel's process name)."""
    if pid == runner:
        return "runner"
    try:
        with open(f"/proc/{pid}/comm") as f:
            comm = f.read().strip()
    except OSError:
        return None
    return comm.rstrip("0123456789") if comm.startswith("hotspot") else None


def _sample_kinds(runner: int, last: dict[int, tuple[str, float]]) -> None:
    """One reading of every mission process's CPU so far, by kind, into ``last``."""
    for d in os.listdir("/proc"):
        if d.isdigit():
            kind = _proc_kind(int(d), runner)
            cpu = None if kind is None else _cpu_s(int(d))
            if cpu is not None:
                last[int(d)] = (kind, cpu)


def _posteriors(robots: int, budget: int) -> int:
    """The fleet posteriors a viewer gets from a whole mission: the start's and one per surfacing."""
    from agents.plan.config import MissionConfig, n_surfacings

    return n_surfacings(MissionConfig(robots=robots, budget=budget).validated()) + 1


def one_mission(variant: str, robots: int, budget: int, port: int, seed: int, tree: Path = ROOT,
                per_kind: bool = False) -> dict:
    """One mission of ``variant`` (off, live, viewer, viewer-raw; ``NAME:`` prefixed for another
    tree): wall time, the mission's CPU (wait4 of `hotspot run`, its reaped children included),
    the viewer's CPU (start-up apart) and messages. ``per_kind``: also the CPU per kind of process,
    read from /proc every 10 ms while the mission runs (the last reading before each exit: a
    process's last <= 10 ms are missed, alike in every variant)."""
    import shutil

    out = Path(tempfile.mkdtemp(prefix=f"bench-live-{variant.replace(':', '-')}-"))
    cmd = [sys.executable, "-m", "agents.cli", "run", "--robots", str(robots), "--budget", str(budget),
           "--seed", str(seed), "--out", str(out), "--json"]
    if not variant.endswith("off"):
        cmd += ["--live", f"127.0.0.1:{port}"]
    env = dict(os.environ, PYTHONPATH=str(tree) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    viewer_cpu = viewer_start_cpu = viewer_msgs = viewer_complete = viewer_got = None
    if "viewer" in variant:  # open before the mission, connected once the server is up
        raw = ["--no-decode"] if variant.endswith("viewer-raw") else []
        nice = ["nice", "-n", "19"] if variant.endswith("viewer-nice") else []
        v = subprocess.Popen([*nice, "node", str(CLIENT), f"ws://127.0.0.1:{port}", "--until-close", "--timeout", "3600",
                              "--wait-server", "120", *raw], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             cwd=CLIENT.parent)
        if v.stderr.readline().strip() != b"waiting":
            v.kill()
            raise RuntimeError("the viewer did not start")
        viewer_start_cpu = _cpu_s(v.pid)  # its modules are loaded: what it spends from here is the mission's
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=tree, env=env)
    last: dict[int, tuple[str, float]] = {}
    got: list[bytes] = []
    if per_kind:
        reader = threading.Thread(target=lambda: got.append(p.stdout.read()), daemon=True)  # stdout never fills
        reader.start()
        while True:  # wait4 reaps it (and its CPU with every child it reaped: robots, recorder)
            pid, status, ru_run = os.wait4(p.pid, os.WNOHANG)
            if pid:
                break
            _sample_kinds(p.pid, last)
            time.sleep(0.01)
        reader.join()
    else:
        got.append(p.stdout.read())
        _, status, ru_run = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    shutil.rmtree(out, ignore_errors=True)
    if p.returncode != 0:
        raise RuntimeError(f"{variant} mission failed (exit {p.returncode})")
    if "viewer" in variant:
        _, status, ru = os.wait4(v.pid, 0)
        v.returncode = os.waitstatus_to_exitcode(status)
        viewer_cpu = ru.ru_utime + ru.ru_stime
        try:  # what the viewer received (every channel's messages, decoded)
            rep = json.loads(v.stdout.read().decode().strip().splitlines()[-1])
            chans = rep.get("channels", {})
            viewer_msgs = sum(int(c.get("count", 0)) for c in chans.values())
            # kept up to the end: every surfacing's posterior (and the start's), and the result
            viewer_got = {"posteriors": chans.get("/fleet/posterior", {}).get("count"),
                          "results": chans.get("/mission/result", {}).get("count")}
            viewer_complete = viewer_got == {"posteriors": _posteriors(robots, budget), "results": 1}
        except (ValueError, IndexError):
            viewer_msgs = None
        v.stderr.close()
    try:  # the summary's account of the live view (logs/live.py, logs/viz.py)
        live = json.loads(got[0]).get("live") if got else None
    except ValueError:
        live = None
    r = {"wall_s": wall, "cpu_s": ru_run.ru_utime + ru_run.ru_stime, "viewer_cpu_s": viewer_cpu, "live": live,
         "viewer_mission_cpu_s": None if viewer_cpu is None else viewer_cpu - (viewer_start_cpu or 0.0),
         "viewer_messages": viewer_msgs, "viewer_complete": viewer_complete,
         "viewer_got": viewer_got}
    if per_kind:
        kinds: dict[str, float] = {}
        for kind, cpu in last.values():
            kinds[kind] = kinds.get(kind, 0.0) + cpu
        if viewer_cpu is not None:
            kinds["viewer"] = r["viewer_mission_cpu_s"]
        kinds["all"] = sum(kinds.values())
        r["kinds"] = kinds
        r["pids"] = {pid: kind for pid, (kind, _) in last.items()}
        if viewer_cpu is not None:
            r["pids"][v.pid] = "viewer"
    return r


VARIANTS = ("off", "live", "viewer", "viewer-raw", "viewer-nice")


def _median_ci(values: list[float], n_boot: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95 % bootstrap interval of the median of ``values`` (percentile method, seeded)."""
    import random

    rng = random.Random(seed)
    meds = sorted(statistics.median(rng.choices(values, k=len(values))) for _ in range(n_boot))
    return meds[int(0.025 * n_boot)], meds[int(0.975 * n_boot) - 1]


def missions(robots: int, budget: int, runs: int, port: int, trees: dict[str, Path] | None = None,
             kinds: tuple[str, ...] = VARIANTS) -> dict:
    """``runs`` rounds of every variant (and tree), the order rotated every round; medians, and
    paired medians (each round's variant minus the same round's off)."""
    trees = trees or {"": ROOT}
    variants = [f"{n}:{v}" if n else v for n in trees for v in kinds]
    res: dict[str, list] = {v: [] for v in variants}
    for name, tree in trees.items():  # untimed: numba's on-disk cache of each tree is filled first
        one_mission(f"{name}:off" if name else "off", robots, 5, port, seed=0, tree=tree)
    for k in range(runs):
        shift = k % len(variants)
        for v in variants[shift:] + variants[:shift]:
            name = v.split(":")[0] if ":" in v else ""
            res[v].append(one_mission(v, robots, budget, port, seed=k, tree=trees[name]))
            sys.stderr.write(f"  run {k + 1}/{runs} {v:14s} {res[v][-1]['wall_s']:6.2f} s wall "
                             f"{res[v][-1]['cpu_s']:6.2f} s cpu  load {os.getloadavg()[0]:.2f}\n")
    med = {v: statistics.median(r["wall_s"] for r in res[v]) for v in variants}
    cpu = {v: statistics.median(r["cpu_s"] for r in res[v]) for v in variants}
    out = {"runs": runs, "robots": robots, "budget": budget, "median_wall_s": med, "median_cpu_s": cpu}
    for n in trees:
        pre = f"{n}:" if n else ""
        off = med[pre + "off"]
        target = max(TARGET_PCT / 100 * off, TARGET_S)
        out[pre + "target_s"] = target
        for v in kinds[1:]:
            d = med[pre + v] - off
            out[f"{pre}{v}_overhead_s"] = d
            out[f"{pre}{v}_overhead_pct"] = 100 * d / off
            out[f"{pre}{v}_within_target"] = d <= target
            pairs = [a["wall_s"] - b["wall_s"] for a, b in zip(res[pre + v], res[pre + "off"])]
            out[f"{pre}{v}_paired_overhead_s"] = statistics.median(pairs)
            out[f"{pre}{v}_paired_ci95_s"] = _median_ci(pairs)
            dc = cpu[pre + v] - cpu[pre + "off"]
            out[f"{pre}{v}_cpu_overhead_s"] = dc
            out[f"{pre}{v}_cpu_overhead_pct"] = 100 * dc / cpu[pre + "off"]
            lv = [r["live"] for r in res[pre + v] if r.get("live")]
            if lv:  # the runner's own account: the view's calls, and the telemetry feed's thread (incl. them)
                out[f"{pre}{v}_view_cpu_s"] = statistics.median(x["view_cpu_s"] for x in lv)
                out[f"{pre}{v}_feed_cpu_s"] = statistics.median((x.get("telemetry") or {}).get("feed_cpu_s", 0.0)
                                                                for x in lv)
                out[f"{pre}{v}_published"] = statistics.median(x["published"] for x in lv)
        for v in (k for k in kinds if "viewer" in k):
            out[f"{pre}{v}_cpu_s_median"] = statistics.median(r["viewer_cpu_s"] for r in res[pre + v])
            out[f"{pre}{v}_mission_cpu_s_median"] = statistics.median(r["viewer_mission_cpu_s"] for r in res[pre + v])
            got = [r["viewer_messages"] for r in res[pre + v] if r["viewer_messages"] is not None]
            out[f"{pre}{v}_messages_median"] = statistics.median(got) if got else None
            out[f"{pre}{v}_complete_runs"] = sum(bool(r["viewer_complete"]) for r in res[pre + v])
    out["variants"] = list(kinds)
    out["raw"] = res
    return out


# ----------------------------------------------------------------------------- the feed path
def _in_process_trace(robots: int, budget: int, epoch_steps: int):
    """Run an in-process mission and keep what the robots would publish, per step and surfacing."""
    from agents.plan.config import MissionConfig, is_surfacing
    from agents.mission.inprocess import InProcessFleet
    from field.spec import load_field

    cfg = MissionConfig(mission="bench-live", robots=robots, budget=budget, epoch_steps=epoch_steps).validated()
    field = load_field(cfg.field)
    fleet = InProcessFleet(cfg, field)
    fleet.start()
    steps, surfaces = [], []
    for t in range(1, cfg.n_steps + 1):
        for node, rec in fleet.step(t):
            steps.append((node.rid, rec["t"], rec["pos"][0], rec["pos"][1], node.robot.heading))
        fleet.surface(t)
        if is_surfacing(t, cfg):
            rs = [n.robot for n in fleet.nodes.values()]
            surfaces.append((t, [(r.rid, r.generators.copy() if r.generators is not None else None,
                                  sorted(r.known_positions), r.gp.mean.copy(), r.gp.std.copy()) for r in rs]))
    fleet.report()
    fleet.close()
    return cfg, field, steps, surfaces


class _Robot:
    """What VizPublisher.surface reads of a robot, from a recorded surfacing."""

    def __init__(self, rid, gens, ids, mean, std, shape):
        class _S:
            pass
        self.rid, self.generators = rid, gens
        self.known_positions = {i: None for i in ids}
        self.gp = _S()
        self.gp.mean, self.gp.std = mean, std
        self.s = _S()
        self.s.grid = _S()
        self.s.grid.shape = shape


def feed_path(robots: int, budget: int, epoch_steps: int) -> dict:
    from comms.session import free_tcp_port, open_session
    from logs.live import LiveView
    from logs.view import FieldInfo
    from logs.viz import VizPublisher, VizSubscriber

    cfg, field, steps, surfaces = _in_process_trace(robots, budget, epoch_steps)
    shape = field.grid(cfg.grid_n).shape
    res = {"steps": len(steps), "surfacings": len(surfaces)}
    for watched in (False, True):
        ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        with open_session([ep]) as runner, open_session(None, [ep]) as fleet_s:
            view = LiveView("127.0.0.1", 0, FieldInfo.from_field(field, cfg.grid_n))
            view.add_robots(range(robots))
            client = None
            sub = None
            if watched:
                client = subprocess.Popen(["node", str(CLIENT), view.url, "--until-close", "--timeout", "600"],
                                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=CLIENT.parent)
                view.wait_for_subscriptions(len(view.sink.channels), 30)
                sub = VizSubscriber(runner, cfg.mission, robots, view, shape)
            pubs = [VizPublisher(fleet_s, cfg.mission, r) for r in range(robots)]
            if watched:
                for p in pubs:
                    for pub in (p.pub, p.grid_pub):
                        seen = threading.Event()
                        lst = pub.declare_matching_listener(lambda st, e=seen: st.matching and e.set())
                        pub.matching_status.matching or seen.wait(20)
                        lst.undeclare()
            t0 = time.perf_counter()
            for rid, t, lon, lat, h in steps:
                pubs[rid].pose(t, lon, lat, h)
            per_step = (time.perf_counter() - t0) / len(steps)
            t0 = time.perf_counter()
            for k, (t, rs) in enumerate(surfaces):
                for rid, gens, ids, mean, std in rs:
                    pubs[rid].surface(t, k + 1, _Robot(rid, gens, ids, mean, std, shape), {},
                                      live=[i for i in range(robots) if i != rid])
            per_surf = (time.perf_counter() - t0) / len(surfaces)
            key = "subscribed" if watched else "no_subscriber"
            res[f"robot_pose_put_us_{key}"] = per_step * 1e6
            res[f"robot_surfacing_puts_ms_{key}"] = per_surf * 1e3 / robots
            # runner side: the same telemetry straight into LiveView (what VizSubscriber calls)
            t0 = time.perf_counter()
            for rid, t, lon, lat, h in steps:
                view.pose(rid, t, lon, lat, h)
            view_step = (time.perf_counter() - t0) / len(steps)
            t0 = time.perf_counter()
            for k, (t, rs) in enumerate(surfaces):
                for rid, gens, ids, mean, std in rs:
                    view.surface(rid, t, k + 1, gens, ids, {})
                low = min(rs, key=lambda x: x[0])
                view.posterior(low[0], t, k + 1, low[3].reshape(shape), low[4].reshape(shape))
            view_surf = (time.perf_counter() - t0) / len(surfaces)
            vkey = "with_client" if watched else "no_client"
            res[f"runner_view_per_step_us_{vkey}"] = view_step * 1e6
            res[f"runner_view_per_surfacing_ms_{vkey}"] = view_surf * 1e3
            for p in pubs:
                p.close()
            if sub:
                sub.close()
            view.close()
            if client:
                _, status, ru = os.wait4(client.pid, 0)
                res["viewer_cpu_s"] = ru.ru_utime + ru.ru_stime
                client.stdout.read()
    return res


def ledger(robots: int, budget: int, epoch_steps: int, repeat: int = 5) -> dict:
    """CPU seconds (process time: every thread of this process, the SDK's and Zenoh's included) of
    the runner's view over a whole mission's telemetry, medians of ``repeat``: with no client, and
    with every channel subscribed (an MCAP sink on the server's context stands in for a viewer:
    every message is then built, converted and encoded as for a client). Machine-load-robust
    where whole-mission wall times on a shared machine are not."""
    import foxglove

    from logs.live import LiveView
    from logs.view import FieldInfo

    cfg, field, steps, surfaces = _in_process_trace(robots, budget, epoch_steps)
    shape = field.grid(cfg.grid_n).shape
    info = FieldInfo.from_field(field, cfg.grid_n)
    res = {}
    for watched in (False, True):
        runs = []
        for k in range(repeat):
            view = LiveView("127.0.0.1", 0, info)
            view.add_robots(range(robots))
            sink = None
            if watched:
                sink = foxglove.open_mcap(Path(tempfile.gettempdir()) / f"bench-live-ledger-{os.getpid()}.mcap",
                                          allow_overwrite=True, context=view.context)
            t0 = time.process_time()
            view.start(0)
            by_t: dict = {}
            for rid, t, lon, lat, h in steps:
                by_t.setdefault(t, []).append((rid, lon, lat, h))
            surf = dict(surfaces)
            for t in sorted(by_t):
                for rid, lon, lat, h in by_t[t]:
                    view.pose(rid, t, lon, lat, h)
                if t in surf:
                    k_epoch = sorted(surf).index(t) + 1
                    for rid, gens, ids, mean, std in surf[t]:
                        view.surface(rid, t, k_epoch, gens, ids, {})
                    low = min(surf[t], key=lambda x: x[0])
                    view.posterior(low[0], t, k_epoch, low[3].reshape(shape), low[4].reshape(shape))
            view.final(cfg.n_steps, [0.0, 0.0], None, {"terminal_regret_pct": 0.0})
            runs.append(time.process_time() - t0)
            if sink is not None:
                sink.close()
            view.close()
        res["view_cpu_s_" + ("subscribed" if watched else "no_client")] = statistics.median(runs)
    return res


def per_process(robots: int, budget: int, runs: int, port: int, kinds: tuple[str, ...] = ("off", "live")) -> dict:
    """CPU (user + sys) per kind of process of a mission, variants ``kinds`` (off, live, viewer:
    the viewer's CPU from its start-up on), ``runs`` interleaved rounds, medians: where the live
    view's cost lands."""
    res: dict[str, list[dict]] = {v: [] for v in kinds}
    for i in range(runs):
        shift = i % len(kinds)
        for variant in kinds[shift:] + kinds[:shift]:
            agg = one_mission(variant, robots, budget, port, seed=i, per_kind=True)["kinds"]
            res[variant].append(agg)
            print(f"  run {i + 1}/{runs} {variant:6s} " + " ".join(f"{k} {v:.2f}" for k, v in sorted(agg.items())),
                  file=sys.stderr)
    names = sorted(set().union(*(r for rs in res.values() for r in rs)))
    med = {v: {k: statistics.median(r.get(k, 0.0) for r in rs) for k in names} for v, rs in res.items()}
    return {"runs": runs, "variants": list(kinds), "median_cpu_s": med,
            "minus_off_s": {v: {k: med[v][k] - med["off"][k] for k in names} for v in kinds if v != "off"}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--budget", type=int, default=130)
    ap.add_argument("--epoch-steps", type=int, default=10)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--port", type=int, default=18765)
    ap.add_argument("--feed-only", action="store_true", help="measure the feed path only")
    ap.add_argument("--missions-only", action="store_true", help="skip the feed path")
    ap.add_argument("--ledger", action="store_true",
                    help="only the runner view's CPU over a mission's telemetry (no client / subscribed)")
    ap.add_argument("--src", default=None, metavar="DIR",
                    help="with --ledger: import the view from this source tree (e.g. the code before a change)")
    ap.add_argument("--tree", action="append", default=[], metavar="NAME=DIR",
                    help="also run the variants from the source tree DIR, interleaved (repeatable)")
    ap.add_argument("--per-process", action="store_true",
                    help="only: CPU per kind of process (runner, robots, recorder, launcher), off against --live "
                         "with nobody watching, --runs interleaved rounds")
    ap.add_argument("--variants", default=None, metavar="V,V,...",
                    help=f"which of {','.join(VARIANTS)} to run (off always; default all, with --per-process off,live)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    kinds = VARIANTS if not a.per_process else ("off", "live")
    if a.variants is not None:
        asked = [v.strip() for v in a.variants.split(",") if v.strip()]
        if not asked or any(v not in VARIANTS for v in asked):
            _bad(f"--variants wants a comma-separated subset of {','.join(VARIANTS)}, got {a.variants!r}")
        kinds = ("off", *[v for v in VARIANTS[1:] if v in asked])
        if len(kinds) < 2:
            _bad("--variants needs at least one variant besides off")
    for name in ("robots", "budget", "runs", "epoch_steps"):
        if getattr(a, name) < 1:
            _bad(f"--{name.replace('_', '-')} must be a positive integer, got {getattr(a, name)}")
    if not 0 < a.port < 65536:
        _bad(f"--port must be in 1..65535, got {a.port}")
    if a.ledger:
        if a.src:
            sys.path.insert(0, str(Path(a.src).resolve()))
        sys.path.insert(1, str(ROOT / "benchmarks"))
        from baseline import baseline_s

        b0 = baseline_s()
        led = ledger(a.robots, a.budget, a.epoch_steps)
        led.update(baseline_s=[round(b0, 3), round(baseline_s(), 3)],
                   loadavg=os.getloadavg(), src=a.src or str(ROOT))
        print(json.dumps(led, indent=2) if a.json else "\n".join(f"{k:28s} {v}" for k, v in led.items()))
        return 0
    if a.per_process:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from baseline import baseline_s

        b0 = baseline_s()
        pp = per_process(a.robots, a.budget, a.runs, a.port, kinds)
        pp.update(baseline_s=[round(b0, 3), round(baseline_s(), 3)], loadavg=os.getloadavg())
        if a.json:
            print(json.dumps(pp, indent=2))
        else:
            print(f"CPU per kind of process, medians of {a.runs} interleaved rounds (baseline "
                  f"{pp['baseline_s'][0]:.3f} / {pp['baseline_s'][1]:.3f} s):")
            med, diff = pp["median_cpu_s"], pp["minus_off_s"]
            for k in med["off"]:
                print(f"  {k:16s} off {med['off'][k]:6.2f} s" + "".join(
                    f"  {v} {med[v][k]:6.2f} s ({diff[v][k]:+.2f})" for v in pp["variants"][1:]))
        return 0
    trees = None
    if a.tree:
        trees = {"": ROOT}
        for item in a.tree:
            name, _, d = item.partition("=")
            if not name or not d or not Path(d, "agents").is_dir():
                _bad(f"--tree wants NAME=DIR with DIR a source tree, got {item!r}")
            trees[name] = Path(d).resolve()
        trees["now"] = trees.pop("")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from baseline import baseline_s

    out = {"baseline_s": [round(baseline_s(), 3)], "loadavg": [os.getloadavg()]}
    if not a.missions_only:
        out["feed"] = feed_path(a.robots, a.budget, a.epoch_steps)
    if not a.feed_only:
        if has_live_flag():
            out["missions"] = missions(a.robots, a.budget, a.runs, a.port,
                                       None if trees is None else {k: (ROOT if k == "now" else v)
                                                                   for k, v in trees.items()}, kinds)
        else:
            out["missions"] = None
            out["note"] = "`hotspot run --live` does not exist yet: whole-mission runs skipped"
    out["baseline_s"].append(round(baseline_s(), 3))
    out["loadavg"].append(os.getloadavg())
    if a.json:
        print(json.dumps(out, indent=2, default=float))
        return 0
    print(f"same-run baseline {out['baseline_s'][0]:.3f} / {out['baseline_s'][1]:.3f} s; load average "
          f"{out['loadavg'][0][0]:.2f} / {out['loadavg'][1][0]:.2f}")
    f = out.get("feed")
    if f:
        print(f"feed path ({a.robots} robots, {f['steps']} robot steps, {f['surfacings']} surfacings):")
        for k, v in f.items():
            if k not in ("steps", "surfacings"):
                print(f"  {k:44s} {v:10.3f}")
    m = out.get("missions")
    if m:
        print(f"whole missions, medians of {m['runs']} interleaved runs:")
        for v, w in m["median_wall_s"].items():
            print(f"  {v:14s} {w:8.2f} s wall {m['median_cpu_s'][v]:8.2f} s cpu")
        for pre in sorted({v.rsplit(":", 1)[0] + ":" if ":" in v else "" for v in m["median_wall_s"]}):
            for v in m["variants"][1:]:
                print(f"  {pre}{v} overhead {m[f'{pre}{v}_overhead_s']:+.2f} s ({m[f'{pre}{v}_overhead_pct']:+.1f} %), "
                      f"{'within' if m[f'{pre}{v}_within_target'] else 'OVER'} target {m[pre + 'target_s']:.2f} s; "
                      f"paired median {m[f'{pre}{v}_paired_overhead_s']:+.2f} s "
                      f"(95 % CI {m[f'{pre}{v}_paired_ci95_s'][0]:+.2f}..{m[f'{pre}{v}_paired_ci95_s'][1]:+.2f}); "
                      f"CPU {m[f'{pre}{v}_cpu_overhead_s']:+.2f} s ({m[f'{pre}{v}_cpu_overhead_pct']:+.1f} %)")
            for v in m["variants"][1:]:
                if f"{pre}{v}_feed_cpu_s" in m:
                    print(f"  {pre}{v} runner's live work (its summary): telemetry feed thread "
                          f"{m[f'{pre}{v}_feed_cpu_s']:.3f} s CPU, of which the view {m[f'{pre}{v}_view_cpu_s']:.3f} s; "
                          f"{m[f'{pre}{v}_published']:.0f} messages published to clients")
            for v in (k for k in m["variants"] if "viewer" in k):
                print(f"  {pre}{v} CPU (its own process) {m[pre + v + '_cpu_s_median']:.2f} s, of which during the "
                      f"mission {m[pre + v + '_mission_cpu_s_median']:.2f} s; messages received "
                      f"{m[pre + v + '_messages_median']}; every posterior and the result in "
                      f"{m[pre + v + '_complete_runs']} of {m['runs']} runs")
    elif "note" in out:
        print(out["note"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
