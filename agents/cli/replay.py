"""`hotspot replay info|report|play|recover`: look into, re-publish and analyse recordings."""

from __future__ import annotations

from agents.cli.args import positive
from agents.system.environment import size_zenoh_runtime

#: what --out names, per replay verb
OUT = {"report": "dir", "recover": "file"}


def add_parser(sub, command) -> None:
    from agents.cli.args import Parser

    rp = command(sub, "replay", help="look into, re-publish and analyse recordings")
    rsub = rp.add_subparsers(dest="replay_cmd", required=True, parser_class=Parser)
    ri = command(rsub, "info", help="like ros2 bag info")
    ri.add_argument("file", help="an MCAP file, or a mission directory (each of its MCAP files)")
    ri.add_argument("--json", action="store_true", help="print one JSON document instead of the table")
    rr = command(rsub, "report", help="rebuild the mission's metrics and plots from recordings alone")
    rr.add_argument("path", help="a mission directory or an MCAP file")
    rr.add_argument("--out", default=None, help="directory for the rebuilt summary and pictures")
    rr.add_argument("--json", action="store_true", help="print the rebuilt summary as one JSON document")
    rpl = command(rsub, "play", help="re-publish recorded messages over Zenoh, or serve them to Foxglove")
    rpl.add_argument("files", nargs="+", help="MCAP files or mission directories (each message served once)")
    rpl.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", default=None, metavar="[HOST:]PORT",
                     help="serve to Foxglove with play/pause/seek/speed (default 127.0.0.1:8765) instead of Zenoh")
    speed = rpl.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=positive, default=None, metavar="FACTOR",
                       help="speed factor, as ros2 bag play: one mission step is one second, so 1 plays a step a "
                            "second and 10 ten (default 1)")
    speed.add_argument("--steps-per-second", type=positive, default=None, metavar="N",
                       help="the same speed given as mission steps per wall second")
    rpl.add_argument("--start-offset", type=float, default=0.0, metavar="T",
                     help="start at mission time T (steps)")
    rpl.add_argument("--topics", nargs="*", default=None, help="only these channels (exact topic names)")
    rpl.add_argument("--loop", action="store_true", help="play again from the start when the end is reached")
    rpl.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to publish through (repeatable)")
    rpl.add_argument("--listen", default=None, help="this player's Zenoh endpoint")
    rpl.add_argument("--prefix", default="replay",
                     help="publish under PREFIX/ instead of the live key space (default replay; '' for none)")
    rrec = command(rsub, "recover", help="write a well-formed copy of an unfinished recording")
    rrec.add_argument("file", help="the unfinished MCAP file")
    rrec.add_argument("--out", required=True, help="the well-formed copy to write (never the input)")


def main(a) -> int:
    size_zenoh_runtime(None)
    if a.replay_cmd == "report":
        from agents.results.report import report_main

        return report_main(a.path, a.out, as_json=a.json)
    if a.replay_cmd == "info":
        from logs.replay import info_main

        return info_main(a.file, as_json=a.json)
    if a.replay_cmd == "recover":
        from logs.replay import recover_main

        return recover_main(a.file, a.out)
    from logs.replay import PlayOptions, play_main

    # --rate is a speed factor on the 1 step = 1 s time base
    return play_main(PlayOptions(files=tuple(a.files), rate=a.steps_per_second or a.rate or 1.0,
                                 start_offset=a.start_offset, topics=None if a.topics is None else tuple(a.topics),
                                 loop=a.loop, foxglove=a.foxglove, connect=tuple(a.connect), listen=a.listen,
                                 prefix=a.prefix))
