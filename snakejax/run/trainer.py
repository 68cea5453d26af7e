"""The training loop's scorer and one iteration: :class:`Trainer`.

A :class:`Trainer` turns a :class:`~snakejax.run.plan.TrainConfig` into the batched objective
the strategy asks and tells: every candidate scored as the mean of ``replicas`` nudged copies
(common nudges across candidates), on every training slope, each copy in its own model
variation where ``model_ranges`` are set; :meth:`Trainer.rescore` measures the winner afresh.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ..engine import distributed
from ..model.spec import WormSpec
from ..search import anneal
from ..task.objective import horizon_steps
from .plan import TrainConfig


class Trainer:
    """Runs annealing on the worm, one jitted ask/tell per iteration, with checkpoints."""

    def __init__(self, config: TrainConfig, spec: WormSpec | None = None):
        self.config = config
        self.spec = config.worm_spec() if spec is None else spec
        self.layout = config.layout(self.spec)
        self.objective = config.objective()
        self.n_steps = horizon_steps(self.objective, config.dt)
        self.model_ranges = config.ranges()
        lo, hi = self.layout.bounds()
        f = jnp.dtype(config.dtype)
        self.strategy = anneal.make_strategy(config.strategy, jnp.asarray(lo, f), jnp.asarray(hi, f),
                                             population=config.population,
                                             start=np.asarray(config.init) if config.init else None)
        self.acfg = jax.tree_util.tree_map(
            lambda x: x.astype(f) if eqx_is_float(x) else x, config.anneal_config()
        )
        self.key = jax.random.PRNGKey(config.seed)
        self._ask = jax.jit(lambda k, st: self.strategy.ask(k, st, self.acfg))
        self._tell = jax.jit(lambda k, st, pop, s, v: self.strategy.tell(k, st, pop, s, v, self.acfg))
        self.best_se = float("nan")  # standard error of the best-so-far's score (host side)

    @property
    def steps_per_candidate(self) -> int:
        """Simulated steps spent on one candidate: horizon × replicas × slopes × terrains."""
        return self.n_steps * self.config.replicas * len(self.config.slopes) * self.config.terrains

    def init_state(self) -> anneal.AnnealState:
        return self.strategy.init(anneal.init_key(self.key), self.acfg)

    def evaluate(self, population: np.ndarray, iteration: int = 0):
        """Score (K, P) candidates; returns (scores (K,), valid (K,)).  See :meth:`score`."""
        mean, valid, _ = self.score(population, iteration)
        return mean, valid

    def score(self, population: np.ndarray, iteration: int = 0):
        """Score (K, P) candidates on every slope; returns (mean (K,), valid (K,), se (K,)).

        With several slopes a copy's score is their mean (or min, ``aggregate="min"``: the
        worst case) and it is valid only if valid on every slope.  With ``replicas = R > 1``
        every candidate is scored as the mean of R copies: itself and R − 1 copies whose
        parameters are nudged by ``replica_noise`` (Gaussian, relative to each box side, drawn
        from (seed, iteration), so resumes repeat them; with ``common_nudges`` the same R − 1
        nudges for every candidate, so candidates are compared on common noise): an estimate
        of the *expected* speed under the rollouts' chaos, which one chaotic rollout overstates
        for the lucky candidates a search selects.  With ``model_ranges`` every copy (the
        first too) also runs its own model variation drawn from them (common to all candidates
        with ``common_nudges``, like the nudges).  ``se`` is that mean's standard error
        (std over the copies / √R; NaN for R = 1).  With ``terrains = K > 1`` (bumps) every
        copy is scored on K seeded fields and averaged (domain randomisation), valid only if
        valid on all.
        """
        theta = np.clip(np.asarray(population, np.float64), *self.layout.bounds())
        K, R = theta.shape[0], self.config.replicas
        if R > 1:
            rng = np.random.default_rng([self.config.seed, int(iteration), 0x5EED])
            shape = (R - 1, 1 if self.config.common_nudges else K, theta.shape[1])
            theta = np.concatenate([theta, self.nudged(theta, rng.standard_normal(shape)).reshape(-1, theta.shape[1])])
        factors = None
        if not self.model_ranges.is_nominal:  # a stream of its own: nudges stay what they were
            rng = np.random.default_rng([self.config.seed, int(iteration), 0x30DE1])
            n = R if self.config.common_nudges else R * K
            factors = self.model_ranges.draw(rng, n).reshape(R, -1, 5)
            factors = np.broadcast_to(factors, (R, K, 5)).reshape(R * K, 5)
        agg, ok = self.score_copies(theta, factors)
        agg, ok = agg.reshape(R, K), ok.reshape(R, K)
        se = agg.std(0, ddof=1) / math.sqrt(R) if R > 1 else np.full(K, np.nan)
        return agg.mean(0), ok.all(0), se

    def nudged(self, theta: np.ndarray, z: np.ndarray) -> np.ndarray:
        """``theta`` (K, P) nudged by standard normals ``z`` (..., K or 1, P): ``replica_noise``
        of each box side, clipped to the box."""
        lo, hi = self.layout.bounds()
        return np.clip(theta[None] + self.config.replica_noise * (hi - lo) * z, lo, hi)

    def score_copies(self, theta: np.ndarray, factors: np.ndarray | None = None):
        """One score per row of ``theta`` (n, P), each run with its row of model ``factors``
        (n, 5) (None: the model itself): the mean over the terrains, then the slopes combined
        by ``aggregate`` (mean, or min: the worst case); returns (scores (n,), valid (n,))."""
        scores, valid = [], []
        for slope in self.config.slopes:
            out = distributed.shared_evaluate(  # each process of a multi-process run scores its share
                theta,
                spec=self.spec,
                terrain=self.config.terrain_for(slope),
                terrains=self.config.terrains,
                friction=self.config.friction,
                dt=self.config.dt,
                config=self.objective,
                layout=self.layout,
                dtype=self.config.dtype,
                n_steps=self.n_steps,
                variation=factors,
            )
            sc, ok = np.asarray(out.score, np.float64), np.asarray(out.valid)
            if self.config.terrains > 1:  # (n, n_terrains): mean over the fields
                sc, ok = sc.mean(-1), ok.all(-1)
            scores.append(sc)
            valid.append(ok)
        scores, valid = np.stack(scores), np.stack(valid)  # (n_slopes, n)
        agg = scores.mean(0) if self.config.aggregate == "mean" else scores.min(0)
        return agg, valid.all(0)

    def rescore(self, theta: np.ndarray) -> dict:
        """The expected speed of one controller ``theta`` (P,), measured afresh: its nominal
        score (the model itself) and the mean of ``config.rescore`` nudged copies drawn from a
        stream the search never used (seed, ``0xF4E5``), each in a model variation of its own
        where ``model_ranges`` are set, so a winner selected on its training copies is not
        flattered by them.  Blown-up or fallen copies count as invalid (score 0 when fallen,
        as the objective scores them; blown-up copies are left out and counted)."""
        theta = np.clip(np.asarray(theta, np.float64), *self.layout.bounds())[None]
        n = self.config.rescore
        rng = np.random.default_rng([self.config.seed, 0xF4E5])
        copies = self.nudged(theta, rng.standard_normal((n, 1, theta.shape[1]))).reshape(n, -1) if n else theta[:0]
        factors = None
        if not self.model_ranges.is_nominal:
            draws = self.model_ranges.draw(np.random.default_rng([self.config.seed, 0xF4E5, 0x30DE1]), n)
            factors = np.concatenate([np.ones((1, 5)), draws])
        sc, ok = self.score_copies(np.concatenate([theta, copies]), factors)
        nominal, sc, ok = float(sc[0]), sc[1:], ok[1:]
        good = sc[ok]
        out = dict(nominal=nominal, copies=n, valid_copies=int(ok.sum()), noise=self.config.replica_noise,
                   model_ranges=self.config.model_ranges)
        if good.size:
            std = float(good.std(ddof=1)) if good.size > 1 else float("nan")
            out.update(mean=float(good.mean()), std=std, se=std / math.sqrt(good.size))
        else:
            out.update(mean=float("nan"), std=float("nan"), se=float("nan"))
        return out

    def iterate(self, state: anneal.AnnealState):
        """One iteration: returns (new state, history row without wall time)."""
        k_ask, k_tell = anneal.iteration_keys(self.key, state.iteration)
        pop = self._ask(k_ask, state)
        agg, valid, se = self.score(np.asarray(pop), int(state.iteration))
        scores = np.where(valid, agg, np.nan)
        f = pop.dtype
        new = self._tell(k_tell, state, pop, jnp.asarray(scores, f), jnp.asarray(valid))
        ok = np.isfinite(scores)
        if float(new.best_score) != float(state.best_score) and ok.any():  # a new best: this iteration's argmax
            self.best_se = float(se[int(np.nanargmax(np.where(ok, scores, -np.inf)))])
        row = dict(
            iteration=int(new.iteration),
            best_speed=float(new.best_score),
            best_se=self.best_se,
            population_mean=float(np.mean(scores[ok])) if ok.any() else float("nan"),
            population_std=float(np.std(scores[ok])) if ok.any() else float("nan"),
            valid_fraction=float(ok.mean()),
            r=float(new.r),
            temperature=float(new.temperature),
            evaluations=int(new.evaluations),
            sim_steps=int(new.evaluations) * self.steps_per_candidate,
        )
        return new, row


def eqx_is_float(x) -> bool:
    return hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating)
