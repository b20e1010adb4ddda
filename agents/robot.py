"""One robot's brain as a pure state machine: step, surface (merge an inbox), hand back an outbox.

Each step follows Algorithm 1 (AdaptGP-MCTS) / Algorithm 3's inner loop:

1. build the GP-UCB map u(x) = mu_t(x) + beta_t^(1/2) sigma_t(x) on the prediction grid,
   with beta_t = 2 sqrt(t) log(|D| pi^2 / (6 delta)) and t the mission step;
2. plan the next position inside the robot's region (GP-MCTS, Algorithm 2, or boustrophedon);
3. move there and take one noisy measurement (the sensor is the simulator's, passed in);
4. append the sample to the GP (an O(nG) rank-1 update) and move the hyperparameters on
   (TrueGP: fixed; AdaptGP: sigma_t = sigma_0 log t, l_t = l_0 / log t; OptGP: maximise the
   log marginal likelihood).

Samples are identified by (origin robot, sequence number); the dataset is a set keyed by that
identity, so a sample that arrives twice merges silently. The robot keeps, per origin, the highest
contiguous sequence it holds (`have`), which is what its peers use to send exactly what it lacks.

The robot never touches a clock, a file or the network: a robot node (agents/mission/robot_node.py)
drives it, in its own process over Zenoh or with the fleet in one process.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from agents.planning.bst import boustrophedon
from agents.gp.hyper import Hyper, adapt_hyper, fit_hyper
from agents.gp.posterior import GridGP
from agents.planning.mcts import MCTSParams, MCTSPlanner
from agents.planning.partition import generators as compute_generators
from agents.planning.region import Region
from agents.planning.ucb import UCBMap, beta_t
from field import samples
from field.samples import prefix_end

#: AdaptGP's initial signal std (Algorithm 1 input sigma_0 = 1).
ADAPT_SIGMA0 = 1.0
#: OptGP refits the grid posterior only when the per-step optimum moves by more than this.
OPT_REFIT_RTOL = 1e-2



@dataclass
class RobotSetup:
    """Everything a robot needs to know about its mission (derived from MissionConfig)."""

    rid: int
    n_robots: int
    box: object  # field.box.Box
    grid: object  # field.grid.Grid
    true_hyper: Hyper  # TrueGP kernel with the sensor noise as likelihood noise
    noise_std: float
    n_steps: int
    start: tuple[float, float]
    planner: str = "mcts"  # mcts | bst
    gp_mode: str = "true"  # true | adapt | opt
    partition: str = "none"  # voronoi | none
    generator_rule: str = "lloyd"
    step: float = 1.0
    iterations: int = 50
    delta: float = 0.1
    bst_angle: float = 0.0
    bst_region: Region | None = None  # fleet BST: this robot's strip
    mcts_kernel: str = "auto"  # the search loop: compiled (numba) where it applies, or the numpy reference
    epoch_steps: int = 10  # steps between surfacings
    rollout_horizon: str = "mission"  # rollouts of the mission's remaining budget, or of the epoch's steps
    rollout_boundary: str = "redraw"  # a rollout step leaving the region: redrawn, or the rollout's end


def initial_heading(start, box) -> float:
    """Face the domain's centre: a deterministic, start-independent convention."""
    cx = 0.5 * (box.lon_min + box.lon_max)
    cy = 0.5 * (box.lat_min + box.lat_max)
    return math.atan2(cy - start[1], cx - start[0])


def digest_of(samples: dict) -> str:
    """sha256 over a dataset's rows: {(origin, seq): (t, lon, lat, value)} sorted by identity,
    each packed as little-endian int64 (origin, seq, t) then float64 (lon, lat, value). Equal
    digests mean equal samples, value for value, not only the same identities."""
    keys = sorted(samples)
    ints = np.array([(o, s, samples[(o, s)][0]) for o, s in keys], dtype="<i8").reshape(-1, 3)
    flts = np.array([samples[k][1:] for k in keys], dtype="<f8").reshape(-1, 3)
    packed = np.empty(len(keys), dtype=[("i", "<i8", 3), ("f", "<f8", 3)])
    packed["i"], packed["f"] = ints, flts
    return hashlib.sha256(packed.tobytes()).hexdigest()


class Robot:
    def __init__(self, setup: RobotSetup, rng: np.random.Generator):
        self.s = setup
        self.rid = setup.rid
        self.rng = rng
        self.t = 0
        self.pos = np.asarray(setup.start, dtype=float)
        self.heading = initial_heading(setup.start, setup.box)
        self.region = Region.whole(setup.box)
        self.hyper = self._initial_hyper()
        self.refits = 0  # OptGP: steps whose new optimum forced a refit of the grid posterior
        self.fits_not_converged = 0  # OptGP: per-step fits whose L-BFGS-B run did not converge
        self.fit_message: str | None = None  # ... and the last one's message (cleared each step)
        # the whole mission's samples fit without a regrow
        self.gp = GridGP(self.hyper, setup.grid.points, capacity=setup.n_robots * setup.n_steps + 1)
        self.samples: dict[tuple[int, int], tuple[int, float, float, float]] = {}
        self.have: dict[int, int] = {r: -1 for r in range(setup.n_robots)}
        self.own_seq = 0
        self.known_positions: dict[int, np.ndarray] = {self.rid: self.pos.copy()}
        self.generators: np.ndarray | None = None
        # MCTS robots only: building a planner loads the compiled search (numba)
        self.planner = (MCTSPlanner(MCTSParams(step=setup.step, iterations=setup.iterations,
                                               boundary=setup.rollout_boundary), kernel=setup.mcts_kernel)
                        if setup.planner == "mcts" else None)
        self._bst_path = None
        if setup.planner == "bst":
            region = setup.bst_region or Region.whole(setup.box)
            self._bst_path = boustrophedon(region, setup.start, setup.n_steps, step=setup.step, angle=setup.bst_angle)

    # ------------------------------------------------------------------ hyperparameters
    def _initial_hyper(self) -> Hyper:
        if self.s.gp_mode == "true":
            return self.s.true_hyper
        # AdaptGP / OptGP start from sigma_0 = 1, l_0 = the environment's diagonal (Algorithm 1).
        return Hyper(ADAPT_SIGMA0, (self.s.box.diagonal, self.s.box.diagonal), self.s.noise_std,
                     self.s.true_hyper.kernel)

    def advance_hyper(self) -> None:
        """Algorithm 1 line 7 (adapt) or a per-step maximum-likelihood fit (opt)."""
        if self.s.gp_mode == "adapt":
            self.hyper = adapt_hyper(self.t, self.s.box.diagonal, self.s.noise_std, sigma0=ADAPT_SIGMA0,
                                     kernel=self.s.true_hyper.kernel)
            self.gp.set_hyper(self.hyper)
        elif self.s.gp_mode == "opt" and self.gp.n >= 2:
            new, (ok, msg) = fit_hyper(self.gp.X, self.gp.y, init=self.hyper, noise_std=self.s.noise_std,
                                       return_status=True)
            if not ok:  # the fit is still used (the best point L-BFGS-B reached), but counted
                self.fits_not_converged += 1
                self.fit_message = msg
            # A refit of the grid posterior costs O(n^2 G); skip it while the optimum moves by
            # less than OPT_REFIT_RTOL (the posterior stays exact for the kept hyperparameters).
            old = np.array([self.hyper.signal_std, *self.hyper.lengthscales])
            cur = np.array([new.signal_std, *new.lengthscales])
            if np.max(np.abs(cur - old) / old) > OPT_REFIT_RTOL:
                self.hyper = new
                self.gp.set_hyper(new)
                self.refits += 1

    # ------------------------------------------------------------------ stepping
    @property
    def done(self) -> bool:
        return self.t >= self.s.n_steps

    def ucb_map(self, t: int) -> UCBMap:
        return UCBMap(self.s.grid, self.gp.mean, self.gp.std, beta_t(t, self.s.grid.size, self.s.delta))

    def plan(self):
        """Choose the next position for step t+1 (no state change)."""
        t = self.t + 1
        if self._bst_path is not None:
            nxt = self._bst_path[t - 1]
            d = nxt - self.pos
            heading = math.atan2(d[1], d[0]) if np.any(d) else self.heading
            return nxt, heading, {"mode": "bst"}
        ucb = self.ucb_map(t)
        steps_left = self.s.n_steps - t + 1
        return self.planner.plan(self.pos, self.heading, ucb, self.region, steps_left, self.rng,
                                 rollout_left=self.rollout_left(t))

    def rollout_left(self, t: int) -> int:
        """The rollouts' horizon when planning step t: the mission's remaining steps, or (horizon
        "epoch") the steps up to and including the next surfacing (every epoch_steps, and the
        budget's last step), t itself counted."""
        steps_left = self.s.n_steps - t + 1
        if self.s.rollout_horizon != "epoch":
            return steps_left
        e = self.s.epoch_steps
        return min(-(-t // e) * e, self.s.n_steps) - t + 1

    def step(self, sensor) -> dict:
        """Take one step: plan, move, measure with `sensor(pos) -> value`, learn. Returns the record."""
        return self.apply(self.plan(), sensor)

    def apply(self, planned, sensor) -> dict:
        """Move to the planned position, measure, and update the GP (the second half of step)."""
        nxt, heading, stats = planned
        self.t += 1
        self.pos = np.asarray(nxt, dtype=float)
        self.heading = float(heading)
        value = float(sensor(self.pos))
        key = (self.rid, self.own_seq)
        self.samples[key] = (self.t, float(self.pos[0]), float(self.pos[1]), value)
        self.have[self.rid] = self.own_seq
        self.own_seq += 1
        self.known_positions[self.rid] = self.pos.copy()
        self.gp.add(self.pos[None, :], np.array([value]))
        self.fit_message = None
        self.advance_hyper()
        return {
            "t": self.t,
            "pos": [float(self.pos[0]), float(self.pos[1])],
            "heading": self.heading,
            "measurement": value,
            "seq": key[1],
            "action": stats.get("mode", "mcts"),
            "planner": {k: v for k, v in stats.items() if isinstance(v, (int, float, str))} | {"refits": self.refits},
            "hyper": self.hyper.to_dict(),
            "x_hat": self.x_hat().tolist(),
        } | ({"fit_not_converged": self.fit_message} if self.fit_message is not None else {})

    def x_hat(self) -> np.ndarray:
        """The current hotspot estimate: argmax of the posterior mean on the grid."""
        return self.s.grid.points[int(np.argmax(self.gp.mean))]

    # ------------------------------------------------------------------ data exchange
    def sample_rows(self, keys=None) -> list[list]:
        """Samples as wire rows [origin, seq, t, lon, lat, value], sorted by identity."""
        keys = sorted(self.samples if keys is None else keys)
        return [[o, s, *self.samples[(o, s)]] for o, s in keys]

    def merge(self, rows) -> int:
        """Merge samples from peers; duplicates are ignored. One block GP update. Returns # new."""
        new = {}
        for o, s, t, lon, lat, v in rows:
            k = (int(o), int(s))
            if k not in self.samples and k not in new:
                new[k] = (int(t), float(lon), float(lat), float(v))
        if not new:
            return 0
        keys = sorted(new)
        self.samples.update(new)
        X = np.array([[new[k][1], new[k][2]] for k in keys])
        y = np.array([new[k][3] for k in keys])
        self.gp.add(X, y)
        for o in {k[0] for k in keys}:
            self.have[o] = prefix_end(self.samples, o, self.have.get(o, -1))
        return len(keys)

    def digest(self) -> str:
        return digest_of(self.samples)

    # ------------------------------------------------------------------ partition
    def repartition(self, positions: dict[int, np.ndarray], t: int) -> None:
        """Recompute the Voronoi cells from the positions this robot knows (Algorithm 3 line 3).

        Positions of peers not heard from are the last ones known, so stale knowledge gives
        stale cells, as on a real fleet.
        """
        for r, p in positions.items():
            self.known_positions[int(r)] = np.asarray(p, dtype=float)
        if self.s.partition != "voronoi" or self.s.n_robots == 1:
            self.region = Region.whole(self.s.box)
            self.generators = None
            return
        ids = sorted(self.known_positions)
        pos = np.array([self.known_positions[r] for r in ids])
        ucb = self.ucb_map(max(t, 1))
        gens = compute_generators(self.s.generator_rule, pos, self.s.grid.points, ucb.values)
        self.generators = gens
        self.region = Region(self.s.box, gens, owner=ids.index(self.rid))



def final_estimate(rows: np.ndarray, grid, init: Hyper, noise_std: float):
    """After the budget: one full hyperparameter optimisation, then argmax of the posterior mean
    (Algorithm 1, last three lines). `rows` are sample rows; they are sorted by (origin, seq) so
    the result depends on the dataset only, not on the order it was gathered in.

    Returns (x_hat, mu_grid, hyper, (converged, message)) (the fit's L-BFGS-B status).
    """
    rows = samples.as_rows(rows)
    order = np.lexsort((rows[:, samples.SEQ], rows[:, samples.ORIGIN]))
    rows = rows[order]
    X, y = rows[:, samples.XY], rows[:, samples.VALUE]
    if len(rows) >= 2:
        hyper, status = fit_hyper(X, y, init=init, noise_std=noise_std, return_status=True)
    else:
        hyper, status = init, (True, "fewer than 2 samples: no fit")
    gp = GridGP(hyper, grid.points, capacity=max(len(rows), 1))
    if len(rows):
        gp.add(X, y)
    mu = gp.mean.copy()
    return grid.points[int(np.argmax(mu))].copy(), mu, hyper, status
