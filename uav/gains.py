"""Genetic-algorithm selection of the trajectory generator's weights (§3.4.2).

Owns the search for three scale factors (c_Q, c_R, c_S) applied to base weights
Q = c_Q Q0, R = c_R R0, S = c_S S0 of `uav.trajectory.TrajectoryGenerator`, using deap
(population 10, 10 generations, one-point crossover, uniform mutation, tournament
selection, as in the dissertation). It must not generate trajectories itself beyond
calling `uav.trajectory`, and it is the only `uav` module allowed to import deap. Input
checks raise `uav.errors.InputError`.

Genes are log10 scale factors in [LOG_SCALE_LOW, LOG_SCALE_HIGH]; uniform mutation
redraws a gene uniformly within those bounds.

Fitness (maximized)::

    fitness = -mean_j [ ||f_j||_1 + penalty * max(0, e_j / tol - 1) ]

over a fixed set of sample segments j, where ||f_j||_1 is the thrust cost
(`uav.trajectory.thrust_cost`, N) and e_j = ||b_H - target_j|| the end-point miss (m).
The dissertation's fitness is -||f||_1 alone, but thrust can be lowered by simply not
arriving (smaller accelerations), so a miss beyond the tolerance `tol` is penalized
linearly, `penalty` N per tolerance exceeded (default 1000 N, far above the few N of
thrust that the motion itself costs over hover). Within tolerance the fitness is the
dissertation's.

Reproducibility: deap's operators draw from Python's global `random` module. The run
seeds a local `random.Random(seed)` and a `numpy.random.Generator(seed)`; deap is run
with the global `random` state set from the local one, and the caller's global state is
restored afterwards, so the same seed gives the same result and the caller's random
stream is untouched.
"""

from __future__ import annotations

import contextlib
import itertools
import random
from dataclasses import dataclass

import numpy as np
from deap import algorithms, base, tools

from uav.errors import InputError
from uav.trajectory import (
    DEFAULT_Q,
    DEFAULT_R,
    DEFAULT_S,
    REACH_TOLERANCE,
    TrajectoryGenerator,
    gains_data,
    rest_state,
    thrust_cost,
)

__all__ = [
    "GainSelection",
    "LOG_SCALE_HIGH",
    "LOG_SCALE_LOW",
    "fitness",
    "sample_moves",
    "select_gains",
]

LOG_SCALE_LOW = -3.0  # log10 of the smallest scale factor
LOG_SCALE_HIGH = 3.0  # log10 of the largest scale factor


class _Fitness(base.Fitness):
    weights = (1.0,)


class _Individual(list):
    """Three log10 scale factors [c_Q, c_R, c_S] with a deap fitness."""

    def __init__(self, genes):
        super().__init__(genes)
        self.fitness = _Fitness()


@dataclass(frozen=True)
class GainSelection:
    """Result of `select_gains`.

    scales: (3,) best scale factors (c_Q, c_R, c_S); generator: TrajectoryGenerator with
    the scaled weights Q, R, S; best_fitness: its fitness; history: one dict per
    generation (0 = initial population) with 'generation', 'best', 'mean', 'evaluations'.
    """

    scales: np.ndarray
    generator: TrajectoryGenerator
    Q: np.ndarray
    R: np.ndarray
    S: np.ndarray
    best_fitness: float
    history: list

    def to_data(self, seed: int | None = None) -> dict:
        """The selected weights as plain data (`uav.trajectory.gains_data`) with the scale
        factors, the fitness and (if given) the seed of the run."""
        src = "uav.gains.select_gains" + (f"(seed={seed})" if seed is not None else "")
        return gains_data(self.Q, self.R, self.S, source=src, scales=[float(v) for v in self.scales],
                          fitness=float(self.best_fitness))


def sample_moves(rng: np.random.Generator, n_chains: int = 8, moves_per_chain: int = 4,
                 generator: TrajectoryGenerator | None = None):
    """Fixed sample of planner moves: (x0 (M, 9), targets (M, 3)), M = n_chains * moves_per_chain.

    Each chain starts at rest at the origin and takes random one-cell neighbour moves
    (cell 1 m, 26 directions); every later move starts from the state (b, v, a) that the
    default generator left at the end of the previous one, as in the planner.
    """
    if n_chains < 1 or moves_per_chain < 1:
        raise InputError("n_chains and moves_per_chain must be positive")
    generator = generator or TrajectoryGenerator()
    dirs = np.array([d for d in itertools.product((-1, 0, 1), repeat=3) if any(d)], dtype=float)
    x = rest_state(np.zeros((n_chains, 3)))
    x0s, targets = [], []
    for _ in range(moves_per_chain):
        target = x[:, 0:3] + dirs[rng.integers(0, len(dirs), n_chains)]
        x0s.append(x)
        targets.append(target)
        x = generator.generate(x, target).final_states
    return np.concatenate(x0s), np.concatenate(targets)


def _scaled(scales, Q0, R0, S0):
    c = np.asarray(scales, dtype=float)
    return c[0] * Q0, c[1] * R0, c[2] * S0


def fitness(generator: TrajectoryGenerator, x0, targets, tol: float = REACH_TOLERANCE,
            penalty: float = 1000.0) -> float:
    """Penalized fitness (module docstring) of `generator` on moves x0 (M, 9) -> targets (M, 3)."""
    seg = generator.generate(x0, targets)
    miss = np.linalg.norm(seg.positions[:, -1, :] - np.asarray(targets, dtype=float), axis=1)
    return -float(np.mean(thrust_cost(seg) + penalty * np.maximum(0.0, miss / tol - 1.0)))


@contextlib.contextmanager
def _global_random_from(local: random.Random):
    saved = random.getstate()
    random.seed(local.getrandbits(64))
    try:
        yield
    finally:
        random.setstate(saved)


def select_gains(seed: int = 0, population: int = 10, generations: int = 10,
                 cx_prob: float = 0.7, mut_prob: float = 0.3, gene_mut_prob: float = 0.5,
                 Q0=DEFAULT_Q, R0=DEFAULT_R, S0=DEFAULT_S, h: float | None = None,
                 horizon: int | None = None, tol: float = REACH_TOLERANCE,
                 penalty: float = 1000.0, moves=None) -> GainSelection:
    """Run the GA of §3.4.2 and return the best scale factors (see GainSelection).

    seed: makes the run reproducible; population, generations: GA size (dissertation:
    10 and 10); cx_prob, mut_prob: per-pair crossover and per-individual mutation
    probabilities; gene_mut_prob: per-gene probability of a uniform redraw;
    Q0, R0, S0: base weights that the scale factors multiply; h, horizon: generator
    step (s) and horizon (defaults of `TrajectoryGenerator`); tol (m), penalty (N):
    the miss penalty of the fitness; moves: optional fixed (x0 (M, 9), targets (M, 3)),
    else `sample_moves` drawn from numpy's Generator seeded with `seed`.
    """
    if population < 2 or generations < 1:
        raise InputError("population must be >= 2 and generations >= 1")
    for name, p in (("cx_prob", cx_prob), ("mut_prob", mut_prob), ("gene_mut_prob", gene_mut_prob)):
        if not 0.0 <= p <= 1.0:
            raise InputError(f"{name} must be a probability in [0, 1], got {p}")
    if not (tol > 0 and penalty >= 0 and np.isfinite(tol) and np.isfinite(penalty)):
        raise InputError("tol must be positive and penalty non-negative, both finite")
    kwargs = {k: v for k, v in (("h", h), ("horizon", horizon)) if v is not None}
    local = random.Random(seed)
    if moves is None:
        moves = sample_moves(np.random.default_rng(seed), generator=TrajectoryGenerator(**kwargs))
    x0, targets = moves

    def evaluate(ind):
        Q, R, S = _scaled(10.0 ** np.asarray(ind), Q0, R0, S0)
        return (fitness(TrajectoryGenerator(Q=Q, R=R, S=S, **kwargs), x0, targets, tol, penalty),)

    def mutate(ind):  # uniform mutation: redraw genes within the bounds
        for g in range(len(ind)):
            if random.random() < gene_mut_prob:
                ind[g] = random.uniform(LOG_SCALE_LOW, LOG_SCALE_HIGH)
        return (ind,)

    toolbox = base.Toolbox()
    toolbox.register("evaluate", evaluate)
    toolbox.register("mate", tools.cxOnePoint)
    toolbox.register("mutate", mutate)
    toolbox.register("select", tools.selTournament, tournsize=3)
    stats = tools.Statistics(lambda ind: ind.fitness.values[0])
    stats.register("best", np.max)
    stats.register("mean", np.mean)
    hall = tools.HallOfFame(1)

    with _global_random_from(local):
        pop = [_Individual([random.uniform(LOG_SCALE_LOW, LOG_SCALE_HIGH) for _ in range(3)])
               for _ in range(population)]
        pop, logbook = algorithms.eaSimple(pop, toolbox, cxpb=cx_prob, mutpb=mut_prob,
                                           ngen=generations, stats=stats, halloffame=hall,
                                           verbose=False)
    best = hall[0]
    scales = 10.0 ** np.asarray(best, dtype=float)
    Q, R, S = _scaled(scales, Q0, R0, S0)
    history = [{"generation": int(r["gen"]), "best": float(r["best"]), "mean": float(r["mean"]),
                "evaluations": int(r["nevals"])} for r in logbook]
    return GainSelection(scales, TrajectoryGenerator(Q=Q, R=R, S=S, **kwargs), Q, R, S,
                         float(best.fitness.values[0]), history)
