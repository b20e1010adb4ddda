"""A fleet of robot processes' progress on stderr: each robot's last surfacing heard, the
fleet's mission time and surfacings, the time left.

The runner hears every robot's data envelope at each surfacing (it checks them as a robot would,
agents/mission/runner.py `_on_data`), so the supervisor's `seen_t` per robot is the mission time
of the robot's last surfacing: no extra message and nothing read from the robots' logs. Between
surfacings the line does not move (robots do not publish their steps, and reading their growing
logs would cost the machine they run on).

Shown as the in-process progress is (agents/mission/runner.py `_progress`): on a terminal one
line rewritten in place; elsewhere only with ``--progress``, one line per change; never with
``--json`` unless ``--progress`` is given.
"""

from __future__ import annotations

import sys
import time

from agents.plan.config import n_surfacings


def enabled(opts) -> tuple[bool, bool]:
    """(show progress?, on a terminal?) for these run options (`progress`, `json`)."""
    asked = bool(opts.progress)
    tty = sys.stderr.isatty()
    return (asked or (tty and not opts.json)), tty


def surfacings_at(t: int, cfg) -> int:
    """Surfacings done at mission time t (t = 0's start not counted, as `n_surfacings`)."""
    return t // cfg.epoch_steps + (1 if t == cfg.n_steps and cfg.n_steps % cfg.epoch_steps else 0)


class FleetProgress:
    """``update(robots)`` with {rid: (t of its last surfacing, state)}, state one of 'run',
    'done' (reported), 'lost'; draws a line when it changed. ``close()`` ends the line."""

    def __init__(self, cfg, tty: bool, stream=None):
        self.cfg, self.tty = cfg, tty
        self.stream = stream if stream is not None else sys.stderr
        self.total = n_surfacings(cfg)
        self.t0 = time.monotonic()
        self.last: str | None = None
        self.drawn = False

    @classmethod
    def for_options(cls, cfg, opts) -> "FleetProgress | None":
        show, tty = enabled(opts)
        return cls(cfg, tty) if show else None

    def line(self, robots: dict[int, tuple[int, str]]) -> str:
        n = self.cfg.n_steps
        live = [t for t, state in robots.values() if state != "lost"]
        t = min(live) if live else max((t for t, _ in robots.values()), default=0)
        per = " ".join(f"{rid}:{'lost' if s == 'lost' else 'done' if s == 'done' else t_}"
                       for rid, (t_, s) in sorted(robots.items()))
        text = f"  mission time {t}/{n}, surfacings {surfacings_at(t, self.cfg)}/{self.total}, robots {per}"
        if 0 < t < n:
            text += f", ~{(time.monotonic() - self.t0) / t * (n - t):.0f} s left"
        return text

    def update(self, robots: dict[int, tuple[int, str]]) -> None:
        text = self.line(robots)
        key = text.split(", ~")[0]  # the time left alone changing draws nothing
        if key == self.last:
            return
        self.last = key
        if self.tty:
            self.stream.write(f"\r{text}\x1b[K")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        if self.tty and self.drawn:
            self.stream.write("\n")
            self.stream.flush()
        self.drawn = False


__all__ = ["FleetProgress", "enabled", "surfacings_at"]
