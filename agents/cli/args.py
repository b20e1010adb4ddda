"""The CLI's argparse pieces every verb shares: the parser that fails in one line, the flag types
(each a one-line error naming what it expected), the rollout and kernel flags, and the record of
which flags were typed (`run --config FILE`: the flags given beside it win)."""

from __future__ import annotations

import argparse
import sys

from agents.plan.config import KERNELS, ROLLOUT_BOUNDARIES, ROLLOUT_DEFAULT_FLEET, ROLLOUT_DEFAULT_SINGLE, ROLLOUT_HORIZONS
from field.errors import InputError
from field.validation import PROBABILITY, Interval


class BadInput(InputError):
    """Input the user must fix that only the CLI sees (exit 2)."""


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage + error by default)
        sys.stderr.write(f"hotspot: error: {message} (see {self.prog} --help)\n")
        sys.exit(2)


def parse_starts(text: str):
    """--starts "lon,lat;lon,lat;..." """
    try:
        pts = [[float(v) for v in p.split(",")] for p in text.split(";") if p.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--starts expects 'lon,lat;lon,lat;...', got {text!r}") from None
    if not pts or any(len(p) != 2 for p in pts):
        raise argparse.ArgumentTypeError(f"--starts expects 'lon,lat;lon,lat;...', got {text!r}")
    return pts


def float_in(c: Interval):
    """An argparse type: a float the constraint `c` holds for (field/validation.py), else
    "expected <c.describe()>, got 'TEXT'"."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {c.describe()}, got {text!r}") from None
        if not c.holds(v):
            raise argparse.ArgumentTypeError(f"expected {c.describe()}, got {text!r}")
        return v

    return parse


probability = float_in(PROBABILITY)


positive = float_in(Interval(float, 0, None, "neither"))


non_negative = float_in(Interval(float, 0, None, "left"))


def method_list(text: str) -> list[str]:
    """--methods 'A,B (x, y),C': names split at commas outside parentheses."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch == "(") - (ch == ")")
        if ch == "," and depth <= 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [m.strip() for m in out if m.strip()]


def regex(text: str) -> str:
    import re

    try:
        re.compile(text)
    except re.error as e:
        raise argparse.ArgumentTypeError(f"bad regular expression {text!r}: {e}") from None
    return text


def id_at(text: str):
    """ID@T, as in --crash 2@60."""
    try:
        a, b = text.split("@")
        return int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ID@T (e.g. 2@60), got {text!r}") from None


def add_rollout_flags(g, horizon, boundary) -> None:
    """--rollout-horizon and --rollout-boundary (docs/science.md: the fleet's rollout reading)."""
    g.add_argument("--rollout-horizon", choices=ROLLOUT_HORIZONS, default=horizon,
                   help="GP-MCTS rollouts last the mission's remaining budget or the epoch's remaining steps, "
                        f"minus the node's depth (default: {ROLLOUT_DEFAULT_SINGLE[0]} for one robot, "
                        f"{ROLLOUT_DEFAULT_FLEET[0]} for a fleet)")
    g.add_argument("--rollout-boundary", choices=ROLLOUT_BOUNDARIES, default=boundary,
                   help="a rollout step that leaves the robot's region is redrawn among those inside, or the "
                        f"rollout stops there (default: {ROLLOUT_DEFAULT_SINGLE[1]} for one robot, "
                        f"{ROLLOUT_DEFAULT_FLEET[1]} for a fleet)")


def add_kernel_flag(g, default) -> None:
    g.add_argument("--kernel", choices=KERNELS, default=default,
                   help="the GP's kernel for TrueGP, AdaptGP and OptGP: the paper's squared exponential or a product "
                        f"Matern (nu 3/2, 5/2; docs/science.md) (default {default or 'the configuration default'})")


def track_given(p: argparse.ArgumentParser) -> None:
    """Make every flag of `p` and its subcommands note its destination in the namespace's
    `given` set when it is typed (a flag given with its default value included), so that one
    parse tells the flags the user gave from the defaults (`run --config FILE`: the flags win)."""
    stack = [p]
    while stack:
        q = stack.pop()
        for act in q._actions:
            if isinstance(act, argparse._SubParsersAction):
                stack.extend(act.choices.values())
            elif not isinstance(act, (argparse._HelpAction, argparse._VersionAction)):
                act.__class__ = _tracked(type(act))


_TRACKED: dict = {}


def _tracked(cls):
    if cls not in _TRACKED:
        def __call__(self, parser, namespace, values, option_string=None):
            if not isinstance(getattr(namespace, "given", None), set):
                namespace.given = set()
            namespace.given.add(self.dest)
            return cls.__call__(self, parser, namespace, values, option_string)

        _TRACKED[cls] = type(f"Given{cls.__name__}", (cls,), {"__call__": __call__})
    return _TRACKED[cls]
