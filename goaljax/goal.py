"""GoAL (Goal-driven Active Learning), inside the jitted iteration (``--algo goal``).

One GoAL iteration (paper Algorithm 1; docs/goal.md):

1. collect   DDPG+HER rollouts of ``num_envs`` episodes (trainer.Trainer.collect);
2. score     ``query_candidates`` failed episodes, picked at random, get
             C(φ) = 1[failed] · mean_t c(s_t, g)                                (Eq. 3)
             with c the imitator's Bayesian (Eq. 6) or quantile (Eqs. 4–5) confidence;
3. query     at most ``max_queries_per_iter`` of them, highest C first, with C ≥ t_qry
             and budget left (masked triggers: shapes are static); the frozen expert
             replays each from the episode's own initial physics state toward its goal.
             t_qry is the paper's absolute value (``--query_rule absolute``), a quantile
             of recently scored C (``recent_quantile``), or the quantile of recent C
             that passes, on average, the queries due by a schedule spreading the
             budget over ``query_spread`` env steps (``paced``);
4. relabel   demos go to Ω; a demo step i is an example for its own goal and for the
             goals achieved at s_{i+1} … s_{min(i+N, H)}                    (Sec. 4.1.1)
             (sampled at train time from the stored demo, not materialized);
             the imitator is fine-tuned: 50 epochs of Ω owed per demo, paid as a fixed
             ``imitator_steps`` masked steps per iteration (skipped once no seed owes);
5. store     episodes → replay buffer, with PGS priorities ‖π(s_j,g) − f(s_j,g)‖²   (Eq. 7)
             computed once, when stored (a refresh at sample time would cost H forward
             passes of both nets per sampled transition: ~50× the update's forward work);
6. update    DDPG updates on HER(+PGS) minibatches from R; actor loss
             L^D = λ1 L + λ2 L_e, L_e on the same minibatch, Q-filtered         (Eqs. 1–2)
7. anneal    λ2 = λ2_0 · 0.98^(episodes // 500)                                   (Sec. 5.1)

Decisions where the paper is silent (also in docs/goal.md):

* Before the first demonstration the imitator is untrained: C = +∞ for failed episodes
  (every early failure may be queried), L_e = 0 and PGS priorities are uniform.
* A demo that misses its goal keeps its relabeled (achieved-goal) examples but not the
  examples for the missed goal itself (they would teach a failure).
* The Q-filter (Eq. 1) keeps a sample iff Q(s,f,g) > Q(s,π,g) − η|Q(s,π,g)|, the formula
  as printed (``--q_filter_form printed``, the default). The words beside it ("ensure that
  a transition provided by the demonstrator is significantly better") ask for + η|Q|
  (``text``, the default until the printed form measured better at the paper's η on
  fetch_push and fetch_pick_place).
* c is averaged over action dimensions, and over ``score_steps`` evenly spaced steps of
  the episode (all H with ``--score_steps 0``): the mean of Eq. 3, estimated.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import optax
from flax import struct

from goaljax import ddpg, replay
from goaljax.demos import (AroundDDPG, DemoBuffer, any_across_seeds, as_replay, demo_add, demo_entries, demo_init,
                           demo_sample, q_filter)
from goaljax.imitator import Imitator
from goaljax.trainer import TRACE_COUNT, Carry, Trainer, check_shape, collect_metrics, knob


@struct.dataclass
class GoalCarry:
    base: Carry
    imitator: Any  # params
    imitator_opt: Any
    omega: DemoBuffer
    prio: jax.Array  # (buffer_episodes, H+1) PGS weights, written at replay.slots of base.buffer
    budget_left: jax.Array  # () int32
    owed: jax.Array  # () int32 imitator steps still owed
    recent: Optional["RecentScores"] = None  # --query_rule recent_quantile and paced only
    pending: Optional[jax.Array] = None  # () int32 queries asked of a person, not yet answered (teach only)


# ----- when to query: the recent-quantile and paced rules --------------------------------------
MIN_RECENT = 16  # scores the rule needs before its quantile means anything
OMEGA_REF = 64  # examples of Ω scored each iteration for --query_score relative


@struct.dataclass
class RecentScores:
    """The C of the last ``window`` scored failed episodes (a ring; NaN = empty)."""

    c: jax.Array  # (window,) float32
    ptr: jax.Array  # () int32


def recent_init(window: int) -> RecentScores:
    return RecentScores(jnp.full((window,), jnp.nan, jnp.float32), jnp.zeros((), jnp.int32))


def recent_threshold(r: RecentScores, q, span=None):
    """t_qry of the recent-quantile rule: the q-quantile of the remembered scores, or of
    the newest ``span`` of them (+inf while fewer than MIN_RECENT are known: no query is
    decided on too little)."""
    c = r.c if span is None else jnp.where(recent_age(r) < span, r.c, jnp.nan)
    n = jnp.sum(~jnp.isnan(c))  # recent_push is given finite scores only
    return jnp.where(n >= MIN_RECENT, jnp.nanquantile(c, q), jnp.inf)


def recent_age(r: RecentScores):
    """Scores written since each slot was (0: the newest)."""
    w = r.c.shape[0]
    return (r.ptr - 1 - jnp.arange(w)) % w


def paced_level(rate, n_failed, n_known):
    """The quantile level of the paced rule, for ``n_failed`` failures scored this
    iteration and ``n_known`` scores remembered.

    ``rate`` is the queries this iteration should make on average: each failure is
    queried when its C clears a level such that it passes with probability
    ε = rate / n_failed, so that on average ``rate`` pass whether 2 or 200 failures are
    scored (the recent-quantile rule's fixed level passes a fixed share of them instead:
    20 % of 38 failures on fetch_push, where one query per iteration was always taken).
    A score from the remembered distribution exceeds the k-th smallest of m remembered
    ones with probability 1 − k/(m+1), so the level is the k = (1 − ε)(m + 1) order
    statistic in ``jnp.nanquantile``'s linear positions (level (k−1)/(m−1)); 1 − ε would
    pass ~n/(m+1) more per iteration (+0.2 with 200 failures and m = 1024). Clipped to
    [0, 1]: a window too short for ε passes the window's maximum, ~n/(m+1) per
    iteration."""
    eps = rate / jnp.maximum(n_failed, 1)
    m = jnp.maximum(n_known, 2).astype(jnp.float32)
    return jnp.clip(((1.0 - eps) * (m + 1.0) - 1.0) / (m - 1.0), 0.0, 1.0)


PACED_ORDER = 4  # the paced threshold sits about this many scores from the top of its span


def paced_threshold(r: RecentScores, due, n_failed):
    """The paced rule's t_qry, for ``due`` queries behind schedule and ``n_failed``
    failures scored this iteration.

    The schedule is rate × iterations so far (rate = budget × env steps per iteration /
    ``--query_spread``); ``due`` is that minus the queries made. Each failure then passes
    with probability ε = due / n_failed: the ``paced_level`` quantile of the newest
    PACED_ORDER / ε scores (at least MIN_RECENT, at most the ring); +inf when the run is
    on or ahead of schedule. A fixed level of a fixed ring does not keep the pace: as
    the imitator learns, scores fall below the ones remembered from earlier (point2d,
    the whole 1024-score ring: no query after the 5th iteration of 24 where ~6 were due);
    tying ε to the queries due lowers the threshold until the pace is met, and confidence
    decides which failures, and within a few iterations when."""
    eps = due / jnp.maximum(n_failed, 1)
    span = jnp.clip(jnp.ceil(PACED_ORDER / jnp.maximum(eps, 1e-9)), MIN_RECENT, r.c.shape[0])
    known = jnp.sum((recent_age(r) < span) & ~jnp.isnan(r.c))
    thr = recent_threshold(r, paced_level(due, n_failed, known), span)
    return jnp.where(due > 0, thr, jnp.inf)


def recent_push(r: RecentScores, scores, mask) -> RecentScores:
    """Remember the ``scores`` whose ``mask`` is set (in order), overwriting the oldest."""
    w = r.c.shape[0]
    k = jnp.cumsum(mask.astype(jnp.int32)) - 1
    slot = jnp.where(mask, (r.ptr + k) % w, w)  # w → dropped
    return RecentScores(r.c.at[slot].set(scores.astype(jnp.float32), mode="drop"),
                        (r.ptr + mask.sum().astype(jnp.int32)) % w)


def lambda2_at(gc, episodes, lambda2=None):
    """λ2 = λ2_0 · decay^(episodes // every) (Sec. 5.1: 0.98 every 500 episodes).

    Eq. 2 with λ1 = 1, λ2 = 0.003 (Sec. 5.1) is scale-ambiguous: the paper does not say
    how its L is weighted. Baselines' demo-mode actor loss (the DDPG+Demo the paper
    compares with; --algo ddpg_demo follows its weights) multiplies the RL term by
    prm_loss_weight = 0.001, so λ2 = 0.003 there is 3.0 against our unit-weight L, the
    default. Taken literally (λ2 = 0.003 on our L), λ2·L_e ≤ 0.003 beside an actor loss
    of 0.2–3.7 and GoAL was no faster than HER on fetch_push (1.02×); with 3.0 it
    reached 0.8 in 0.44–0.47× HER's env steps (docs/goal.md)."""
    lam = gc.lambda2 if lambda2 is None else lambda2  # a batched grid's λ2_0
    return lam * gc.lambda2_decay ** (episodes // gc.lambda2_every).astype(jnp.float32)


def paced_rate(budget: int, num_envs: int, horizon: int, spread: int) -> float:
    """The paced rule's queries due per iteration: the budget over ``spread`` env steps."""
    return budget * num_envs * horizon / spread


@dataclasses.dataclass(frozen=True)
class GoalTrainer(AroundDDPG):
    """GoAL around the DDPG+HER ``Trainer`` (same init/chunk interface)."""

    imitator: Imitator
    threshold: float
    budget: int
    # teach: queries are asked of a person outside the graph (host_queries: no in-graph
    # demo; the request leaves in the metrics, its budget reserved, and the answer enters
    # through ``answer``); seed_demos: a --demos file's demos in Ω from the start
    host_queries: bool = False
    seed_demos: Any = None  # a demofile.FileDemos or None

    @property
    def relative(self) -> bool:
        """``--query_score relative``: C is divided by the imitator's mean c on Ω."""
        return self.gc.query_score == "relative" and self.imitator.confidence != "none"

    def member_budget(self, b):
        """This member's query budget, () int32: a batched grid's value (``budget`` is then
        the grid's largest, which sizes Ω), else ``budget``. ``b``: the DDPG+HER carry."""
        return jnp.asarray(knob(b, "query_budget", self.budget), jnp.int32)

    # ----- setup -------------------------------------------------------------------
    def init(self, key, knobs=None) -> GoalCarry:
        e = self.base.env
        k_b, k_i, _ = jax.random.split(key, 3)
        base = self.base.init(k_b, knobs)
        ip = self.imitator.init(k_i, e.observation_size, e.goal_size)
        n_seed = 0 if self.seed_demos is None else self.seed_demos.n
        om = demo_init(max(self.budget + n_seed, 1), e.episode_length, e.observation_size, e.goal_size,
                       e.action_size)
        owed = jnp.zeros((), jnp.int32)
        if n_seed:  # --demos FILE: Ω starts with them, the imitator owes their epochs
            om = demo_add(om, *self.seed_demos.episodes(), jnp.ones(n_seed, bool))
            owed = self.owed_for(om, n_seed, base)
        prio = jnp.ones((self.cfg.ddpg.buffer_episodes, e.episode_length + 1), jnp.float32)
        recent = recent_init(self.gc.query_window) if self.gc.query_rule in ("recent_quantile", "paced") else None
        pending = jnp.zeros((), jnp.int32) if self.host_queries else None
        return GoalCarry(base, ip, self.imitator.tx.init(ip), om, prio, self.member_budget(base), owed, recent,
                         pending)

    def owed_for(self, om: DemoBuffer, n_new, b):
        """Imitator steps owed for ``n_new`` new demos in Ω: ``imitator_epochs`` epochs of
        Ω (as it is now) each (Sec. 5.1: the imitator is fine-tuned on every new demo).
        ``b``: the DDPG+HER carry (a batched grid's window)."""
        per = (self.gc.imitator_epochs
               * jnp.ceil(demo_entries(om, self.window, self.member_window(b)) / self.gc.imitator_batch))
        return jnp.where(n_new > 0, per.astype(jnp.int32) * n_new, 0)

    def answer(self, c: GoalCarry, eps: replay.Episodes, ok, mask) -> GoalCarry:
        """A person's answers to host queries (one seed's carry): the demos whose ``mask``
        is set enter Ω and owe the imitator their epochs; each answered or declined query
        leaves ``pending`` (a declined one is given back to the budget by ``decline``)."""
        n = mask.sum().astype(jnp.int32)
        om = demo_add(c.omega, eps, ok, mask)
        return c.replace(omega=om, owed=c.owed + self.owed_for(om, n, c.base), pending=c.pending - n)

    def decline(self, c: GoalCarry, n) -> GoalCarry:
        """``n`` host queries declined or unanswered: the budget gets them back."""
        return c.replace(budget_left=c.budget_left + n, pending=c.pending - n)

    # ----- imitator --------------------------------------------------------------------
    def train_imitator(self, c: GoalCarry, key):
        """``imitator_steps`` masked Adam steps on Ω while steps are owed."""
        b, imi = c.base, self.imitator

        def one(state, xs):
            ip, opt = state
            k, i = xs
            o, gg, a = demo_sample(c.omega, k, self.gc.imitator_batch, self.window, self.member_window(b))
            no, ng = self.base.normalize_inputs(b, o, gg)
            loss, grad = jax.value_and_grad(imi.loss)(ip, no, ng, a, jax.random.fold_in(k, 7))
            up, opt2 = imi.tx.update(grad, opt, ip)
            ip2 = optax.apply_updates(ip, up)
            on = i < c.owed
            pick = lambda new, old: jax.tree.map(lambda x, y: jnp.where(on, x, y), new, old)
            return (pick(ip2, ip), pick(opt2, opt)), jnp.where(on, loss, jnp.nan)

        n = self.gc.imitator_steps

        def train(state):
            (ip, opt), losses = jax.lax.scan(one, state, (jax.random.split(key, n), jnp.arange(n)))
            return (ip, opt), jnp.nansum(losses)

        # Skipped outright once no seed owes steps: under the seed vmap the predicate is
        # reduced over the seed axis so that the cond stays a cond (not a select); a seed
        # that owes nothing while another does is masked step by step above.
        (ip, opt), lsum = jax.lax.cond(any_across_seeds(c.owed > 0), train,
                                       lambda state: (state, jnp.zeros(())),
                                       (c.imitator, c.imitator_opt))
        paid = jnp.minimum(c.owed, n)
        return c.replace(imitator=ip, imitator_opt=opt, owed=c.owed - paid), (lsum, paid)

    def score_inputs(self, obs, g):
        """The (obs, goal) rows whose c is averaged into each episode's C: ``score_steps``
        evenly spaced steps (all H with 0) of episodes ``obs`` (n, H+1, ·), flattened
        episode by episode: (n · steps, ·) each."""
        H = self.base.env.episode_length
        steps = (jnp.linspace(0, H - 1, self.gc.score_steps).round().astype(jnp.int32)
                 if self.gc.score_steps else jnp.arange(H))
        return obs[:, steps].reshape(-1, obs.shape[-1]), jnp.repeat(g, steps.shape[0], 0)

    def episode_confidence(self, c: GoalCarry, obs, g, key, ref=None):
        """C of each episode ``obs`` (n, H+1, ·) toward ``g`` (n, ·): the mean c over its
        ``score_inputs`` rows (Eq. 3 before its indicator), (n,). ``ref``, (o, g) rows, are
        scored in the same pass (the same dropout masks); returns (C, c of ref, crossing rate)."""
        o, gg = self.score_inputs(obs, g)
        n_scored = o.shape[0]
        n_ref = 0 if ref is None else ref[0].shape[0]
        if ref is not None:
            o, gg = jnp.concatenate([o, ref[0]]), jnp.concatenate([gg, ref[1]])
        conf, cross = self.confidence_of(c, o, gg, key)
        check_shape("confidence", conf, (n_scored + n_ref,))
        return conf[:n_scored].reshape(g.shape[0], -1).mean(1), conf[n_scored:], cross

    def confidence_of(self, c: GoalCarry, o, g, key):
        """c(s, g) for a flat batch of raw obs/goals: (n,), and the quantile crossing rate."""
        no, ng = self.base.normalize_inputs(c.base, o, g)
        return self.imitator.confidence_of(c.imitator, no, ng, key)

    # ----- score and query ----------------------------------------------------------------
    def score_and_query(self, c: GoalCarry, eps: replay.Episodes, s_T, key):
        gc = self.gc
        e = self.base.env
        H = e.episode_length
        n = eps.g.shape[0]
        k_pick, k_conf, k_demo = jax.random.split(key, 3)
        failed = s_T.success < 0.5
        n_cand = min(gc.query_candidates, n) if gc.query_candidates else n
        cand = jax.lax.top_k(jnp.where(failed, jax.random.uniform(k_pick, (n,)), -1.0), n_cand)[1]
        cf = failed[cand]
        ref = None
        if self.relative:  # the imitator's own examples, scored by the same D networks in the same pass
            ref = demo_sample(c.omega, jax.random.fold_in(k_conf, 1), OMEGA_REF, self.window,
                              self.member_window(c.base))[:2]
        C, c_ref, cross = self.episode_confidence(c, eps.obs[cand], eps.g[cand], k_conf, ref)  # Eq. 3, indicator below
        c_omega = jnp.nan
        if self.relative:  # C in units of the imitator's mean c on Ω's examples
            c_omega = jnp.mean(c_ref)
            C = C / jnp.maximum(c_omega, 1e-12)
        if self.imitator.confidence != "none":
            C = jnp.where(c.omega.size > 0, C, jnp.inf)  # untrained imitator: query early failures
        finite = cf & jnp.isfinite(C)
        if gc.query_rule == "paced":  # the queries due by the schedule, the most uncertain failures lately
            rate = knob(c.base, "query_rate", paced_rate(self.budget, self.cfg.env.num_envs, H, gc.query_spread))
            due = rate * (c.base.iteration + 1).astype(jnp.float32) - (self.member_budget(c.base) - c.budget_left)
            thr = paced_threshold(c.recent, due, cf.sum())
        elif c.recent is not None:  # the same meaning for every confidence: the most uncertain (1-q) lately
            thr = recent_threshold(c.recent, gc.query_quantile)
        else:  # the paper's absolute t_qry; without confidence, every failure is eligible
            thr = knob(c.base, "query_threshold", self.threshold) if self.imitator.confidence != "none" else -jnp.inf
        C_eff = jnp.where(cf, C, -jnp.inf)
        cap = min(gc.max_queries_per_iter, n_cand)
        order = jnp.argsort(-C_eff)[:cap]
        r = jnp.arange(cap)
        trigger = cf[order] & (C_eff[order] >= thr) & (r < c.budget_left)  # C = +inf passes any t_qry
        ep = cand[order]
        phys = jax.tree.map(lambda x: x[ep], s_T.init_physics)
        nq = trigger.sum().astype(jnp.int32)
        if self.host_queries:  # asked outside the graph: the request leaves in the metrics, its budget reserved
            ok, om, owed_new = jnp.zeros(cap, jnp.float32), c.omega, jnp.zeros((), jnp.int32)
        else:
            s0 = jax.vmap(e.reset_to)(phys, eps.g[ep])
            demo, ok = self.demo_rollout(s0, k_demo, c.base.knobs)
            om = demo_add(c.omega, demo, ok, trigger)
            owed_new = self.owed_for(om, nq, c.base)
        queried_c = jnp.zeros(n_cand, bool).at[order].set(trigger)
        m = {"queries": nq,
             "conf_queried_sum": jnp.sum(jnp.where(queried_c & finite, C, 0.0)),
             "conf_queried_n": jnp.sum(queried_c & finite),
             "conf_other_sum": jnp.sum(jnp.where(~queried_c & finite, C, 0.0)),
             "conf_other_n": jnp.sum(~queried_c & finite),
             "demo_success_sum": jnp.sum(jnp.where(trigger, ok, 0.0)),
             "quantile_crossing": cross,
             "query_goals": eps.g[ep], "query_mask": trigger, "query_c": C[order], "query_ok": ok,
             "query_threshold": jnp.asarray(thr, jnp.float32),
             "conf_omega": jnp.where(c.omega.size > 0, c_omega, jnp.nan).astype(jnp.float32)}
        if self.host_queries:
            m["query_physics"] = phys
            c = c.replace(pending=c.pending + nq)
        c = c.replace(omega=om, budget_left=c.budget_left - nq, owed=c.owed + owed_new)
        if c.recent is not None:  # decided on earlier scores; this iteration's join them now
            c = c.replace(recent=recent_push(c.recent, C, finite))
        return c, m

    # ----- store with PGS priorities ------------------------------------------------------
    def priorities(self, c: GoalCarry, eps: replay.Episodes):
        """Eq. 7's numerator ‖π(s_j, g) − f(s_j, g)‖² for j = 0..H (uniform before any demo)."""
        n, H1 = eps.obs.shape[:2]
        o = eps.obs.reshape(n * H1, -1)
        gg = jnp.repeat(eps.g, H1, 0)
        no, ng = self.base.normalize_inputs(c.base, o, gg)
        pi = self.base.nets.actor.apply(c.base.params.actor, no, ng)
        d = jnp.sum((pi - self.imitator.act(c.imitator, no, ng)) ** 2, -1).reshape(n, H1) + 1e-6
        return jnp.where(c.omega.size > 0, d, jnp.ones_like(d))

    def store(self, c: GoalCarry, eps, key) -> GoalCarry:
        b = c.base
        prio = c.prio
        if self.gc.pgs:  # written where replay.add puts these episodes
            p = self.priorities(c, eps)
            check_shape("PGS priorities", p, (eps.g.shape[0], prio.shape[1]))
            prio = prio.at[replay.slots(b.buffer, eps.g.shape[0])].set(p)
        return c.replace(base=self.base.store(b, eps, key), prio=prio)

    # ----- update: DDPG + λ2·L_e ----------------------------------------------------------
    def extra_loss(self, actor_params, pi, o, g, aux):
        """Eq. 1 with the Q-filter, on the minibatch of R (Eq. 2: L^D = L + λ2 L_e)."""
        f = aux["f"]
        keep = (q_filter(self.base.nets, aux["critic"], aux.get("eta", self.eta), o, g, f, jax.lax.stop_gradient(pi),
                         self.gc.q_filter_form) & aux["has_demo"])
        per = jnp.sum((pi - f) ** 2, -1)
        le = jnp.sum(jnp.where(keep, per, 0.0)) / jnp.maximum(keep.sum(), 1)
        return aux["lambda2"] * le, {"imitation_loss": le, "q_filter_pass": keep.mean()}

    def demo_rows(self, c: GoalCarry, prio):
        """(demo_fn, n) for Trainer.update with --goal_demo_rows N > 0, else (None, 0).

        Our option, not the paper's (Alg. 1 puts demos in Ω only): rows of Ω's queried
        demos, HER-relabeled, in every minibatch, as ddpg_demo does; rows of R stand in
        while Ω is still empty."""
        n = self.gc.goal_demo_rows
        if not n:
            return None, 0
        tr = self.base

        def demo_fn(k):
            from_demos = replay.sample(as_replay(c.omega), k, n, tr.future_p, tr.env.compute_reward)
            alt = replay.sample(c.base.buffer, jax.random.fold_in(k, 3), n, tr.future_p,
                                tr.env.compute_reward, prio=prio)
            return jax.tree.map(lambda x, y: jnp.where(c.omega.size > 0, x, y), from_demos, alt)

        return demo_fn, n

    def update(self, c: GoalCarry, key):
        """Trainer.update with PGS priorities and λ2·L_e."""
        d, b = self.cfg.ddpg, c.base
        prio = c.prio if self.gc.pgs else None
        has_demo, lam = c.omega.size > 0, lambda2_at(self.gc, b.episodes, knob(b, "lambda2", None))
        eta = knob(b, "q_filter_eta", self.eta)

        def aux_fn(p, k, batch, rows):
            o, _, g = ddpg.prepare(batch, b.o_norm, b.g_norm, d.clip_obs, d.norm_clip)
            return {"critic": p.critic, "has_demo": has_demo, "lambda2": lam, "eta": eta,
                    "f": jax.lax.stop_gradient(self.imitator.act(c.imitator, o, g))}

        demo_fn, n_demo = self.demo_rows(c, prio)
        b, losses = self.base.update(b, key, prio=prio, aux_fn=aux_fn, extra_actor_loss=self.extra_loss,
                                     demo_fn=demo_fn, n_demo=n_demo)
        return c.replace(base=b), losses

    # ----- iteration and chunk ---------------------------------------------------------------
    def iteration(self, c: GoalCarry, _=None):
        TRACE_COUNT["iteration"] += 1
        b = c.base
        key, k_col, k_q, k_imi, k_store, k_upd = jax.random.split(b.key, 6)
        eps, s_T = self.base.collect_states(b, k_col)
        c, m = self.score_and_query(c, eps, s_T, k_q)
        c, (lsum, paid) = self.train_imitator(c, k_imi)
        c = self.store(c, eps, k_store)
        c, losses = self.update(c, k_upd)
        c = c.replace(base=c.base.replace(key=key, iteration=c.base.iteration + 1))
        m = {**m, **collect_metrics(s_T), "imitator_loss_sum": lsum, "imitator_steps": paid,
             "imitator_owed": c.owed, "lambda2": lambda2_at(self.gc, c.base.episodes, knob(c.base, "lambda2", None)),
             **losses}
        return c, m

    def chunk(self, c: GoalCarry):
        return self.chunk_of(c, lambda c: {"queries_used": self.member_budget(c.base) - c.budget_left})


def make_goal_trainer(env, base: Trainer, demonstrator: Callable, host_queries: bool = False,
                      seed_demos=None) -> GoalTrainer:
    """GoAL around ``base`` (whose config has its defaults resolved: config.resolve_defaults);
    ``host_queries``: a person answers the queries (goaljax.teach); ``seed_demos``:
    the ``--demos`` file (a demofile.FileDemos) whose episodes Ω starts with."""
    gc = base.cfg.goal
    imitator = Imitator.make(gc.confidence, gc.imitator_hidden, gc.imitator_layers, env.action_size,
                             gc.imitator_lr, gc.dropout, gc.num_dropout_masks, gc.imitator_train_dropout)
    return GoalTrainer(base, demonstrator, imitator, float(gc.query_threshold), int(gc.query_budget),
                       host_queries, seed_demos)
