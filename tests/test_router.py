"""`hotspot router` (comms/router.py) on loopback: it routes between clients; bad input exits 2.

The mission through a router, with each process in a network namespace of its own, is in
tests/test_netns.py (root only); these run anywhere.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import threading

import zenoh

from comms.session import free_tcp_port
from tests.conftest import hotspot_cmd


def _client(endpoint: str) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", f'["{endpoint}"]')
    return zenoh.open(c)


def test_the_router_carries_data_tokens_and_queries_between_clients_and_stops_on_sigint():
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = subprocess.Popen(hotspot_cmd("router", "--listen", ep), stderr=subprocess.PIPE, text=True,
                              start_new_session=True)
    try:
        line = router.stderr.readline()
        assert "listening on " + ep in line, line
        got, token_seen, done = [], threading.Event(), threading.Event()
        with _client(ep) as a, _client(ep) as b:
            assert a.info.peers_zid() == [] and len(a.info.routers_zid()) == 1  # one link: the router
            sub = b.declare_subscriber("t/**", lambda s: (got.append(s.payload.to_bytes()), done.set()))
            q = b.declare_queryable("cfg", lambda query: query.reply("cfg", b"config"))
            tok = b.liveliness().declare_token("alive/b")  # last: whoever sees it can reach the two above
            live = a.liveliness().declare_subscriber("alive/**", lambda s: token_seen.set(), history=True)
            assert token_seen.wait(10)
            replies = [r.ok.payload.to_bytes() for r in a.get("cfg", timeout=10) if r.ok is not None]
            assert replies == [b"config"]
            a.put("t/x", b"hello")
            assert done.wait(10) and got == [b"hello"]
            for d in (tok, q, live, sub):
                d.undeclare()
        router.send_signal(signal.SIGINT)
        assert router.wait(30) == 0
        assert "router: stopped" in router.stderr.read()
    finally:
        if router.poll() is None:
            router.kill()
            router.wait()


def test_router_bad_input_exits_2_with_one_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        for args, words in ((["--listen", "nonsense"], "bad Zenoh endpoint"),
                            (["--listen", f"tcp/127.0.0.1:{busy}"], "Address already in use"),
                            ([], "--listen")):
            p = subprocess.run(hotspot_cmd("router", *args), capture_output=True, text=True, timeout=60)
            err = p.stderr.strip()
            assert p.returncode == 2 and len(err.splitlines()) == 1 and words in err, (args, err)
