"""The Zenoh driver of the surfacing protocol: one robot process's blocking loop.

`MissionLink` (comms/link.py) receives, decodes and checks envelopes on Zenoh's callback thread
and queues them; it also tracks membership from liveliness tokens. This loop, on the robot's
own thread, feeds what arrived (the queued envelopes, the membership when it changed, a
deadline that passed on the wall clock) to the pure `SurfacingProtocol` (comms/protocol.py) and
hands the actions it returns to `execute` (the robot node publishes, merges, records). It ends
when the protocol says `Surfaced` (after the final surfacing: once reconciled). The supervisor's
verdicts (`link.lost`: the runner's `lost/<id>` liveliness tokens) are fed as `gone`.

A round's deadline is wall-clock time here: `ArmDeadline(seconds)` starts it when the action is
executed, right after the round's own envelope was published.
"""

from __future__ import annotations

import time

from comms.protocol import ArmDeadline, Surfaced


class WallClockDeadline:
    """The one pending round deadline of a robot (a new round replaces the previous one)."""

    def __init__(self):
        self.token: int | None = None
        self.at = 0.0

    def arm(self, action: ArmDeadline) -> None:
        self.token, self.at = action.token, time.monotonic() + action.seconds

    def left(self) -> float:
        return self.at - time.monotonic()


def surface_over_zenoh(link, protocol, execute, begin, deadline: WallClockDeadline, stopped=None) -> Surfaced | None:
    """Run one surfacing to its end. `begin()` starts it in the protocol and returns its first
    actions; `execute(actions)` carries out the protocol's actions (and arms `deadline` on
    ArmDeadline). Returns the Surfaced action, or None if `stopped()` became true first (the
    robot is stopping: the surfacing is abandoned where it is; `link.wake()` makes the wait
    look again)."""
    stopped = stopped or (lambda: False)
    with link.cond:
        envs, link.inbox = link.inbox, []
        alive = set(link.alive)
        departed, link.departed = link.departed, set()
        lost = set(link.lost)
    done = _run(execute, protocol.handle(envs, alive=alive, departed=departed, gone=lost))
    done = _run(execute, begin()) or done
    while done is None:
        with link.cond:
            while (not link.inbox and link.alive == alive and not link.departed and link.lost == lost
                   and deadline.left() > 0 and not stopped()):
                link.cond.wait(max(deadline.left(), 0.0))
            if stopped():
                return None
            envs, link.inbox = link.inbox, []
            changed = link.alive != alive
            alive = set(link.alive)
            departed, link.departed = link.departed, set()
            verdict = link.lost != lost
            lost = set(link.lost)
        fired = deadline.token if deadline.left() <= 0 else None
        done = _run(execute, protocol.handle(envs, alive=alive if changed else None, deadline=fired,
                                             departed=departed, gone=lost if verdict else None))
    return done


def _run(execute, actions) -> Surfaced | None:
    execute(actions)
    return next((a for a in actions if isinstance(a, Surfaced)), None)
