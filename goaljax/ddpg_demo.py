"""DDPG+Demo (Nair et al. 2018, as in openai/baselines' demo mode): ``--algo ddpg_demo``.

The GoAL machinery without queries: Ω holds ``num_demos`` demonstrator episodes
collected up front, from fresh resets (or, with ``--demos FILE``, the file's episodes). In baselines' demo mode (the default) the last
``demo_batch`` rows of every DDPG minibatch are HER-relabeled demo transitions (critic
and Q term included), the normalizers see the demos first, and the actor gets a
behaviour-cloning loss summed over the demo rows that pass Nair's Q-filter
Q(s,a_D) > Q(s,π) (η = 0), weighted aux/prm = 0.0078/0.001; exploration 0.1/0.1
(config.resolve_defaults). ``--no-demo_in_batch`` is an earlier variant: BC on a
separate Ω minibatch (window relabeling), the critic on R only.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

from goaljax import replay
from goaljax.demofile import FileDemos
from goaljax.demos import AroundDDPG, DemoBuffer, as_replay, demo_add, demo_init, demo_sample, q_filter
from goaljax.trainer import TRACE_COUNT, Carry, Trainer, collect_metrics, knob


@struct.dataclass
class DemoCarry:
    base: Carry
    omega: DemoBuffer


@dataclasses.dataclass(frozen=True)
class DemoTrainer(AroundDDPG):
    """DDPG+Demo around the DDPG+HER ``Trainer`` (same init/chunk interface)."""

    num_demos: int

    def init(self, key, knobs=None) -> DemoCarry:
        e = self.base.env
        k_b, _, k_d = jax.random.split(key, 3)  # the middle key was the imitator's (unused here)
        base = self.base.init(k_b, knobs)
        om = demo_init(self.num_demos, e.episode_length, e.observation_size, e.goal_size, e.action_size)
        if isinstance(self.demonstrator, FileDemos):  # --demos FILE: its episodes, the same for every seed
            eps, ok = self.demonstrator.episodes()
        else:
            s = jax.vmap(e.reset)(jax.random.split(k_d, self.num_demos))
            eps, ok = self.demo_rollout(s, jax.random.fold_in(k_d, 1), base.knobs)
        om = demo_add(om, eps, ok, jnp.ones(self.num_demos, bool))
        if self.gc.demo_in_batch:  # baselines' init_demo_buffer(update_stats=True)
            base = self.base.normalize_on(base, eps, jax.random.fold_in(k_d, 2))
        return DemoCarry(base, om)

    def extra_loss(self, actor_params, pi, o, g, aux):
        """Nair et al.'s BC term: Σ over the demo rows passing the Q-filter of ‖π − a_D‖²."""
        if self.gc.demo_in_batch:  # the minibatch's demo rows, where Trainer.update put them
            rows = aux["demo_rows"]
            do, dg, dpi, du = o[rows], g[rows], pi[rows], aux["u_demo"]
        else:  # a separate demo minibatch from Ω, for the BC loss only
            do, dg, du = aux["demo"]
            dpi = self.base.nets.actor.apply(actor_params, do, dg)
        keep = q_filter(self.base.nets, aux["critic"], aux.get("eta", self.eta), do, dg, du,
                        jax.lax.stop_gradient(dpi), self.gc.q_filter_form)
        bc = jnp.sum(jnp.where(keep, jnp.sum((dpi - du) ** 2, -1), 0.0))  # baselines: a sum
        return self.gc.bc_weight * bc, {"imitation_loss": bc / jnp.maximum(keep.sum(), 1),
                                        "q_filter_pass": keep.mean()}

    def update(self, c: DemoCarry, key):
        tr, b, gc = self.base, c.base, self.gc

        def aux_fn(p, k, batch, rows):
            aux = {"critic": p.critic, "eta": knob(b, "q_filter_eta", self.eta)}
            if gc.demo_in_batch:
                aux.update(demo_rows=rows, u_demo=batch.u[rows])
            else:
                do, dg, du = demo_sample(c.omega, k, gc.demo_batch, self.window, self.member_window(b))
                aux["demo"] = (*tr.normalize_inputs(b, do, dg), du)
            return aux

        demo_fn = None
        if gc.demo_in_batch:  # baselines' demo buffer: all of Ω's demos, HER-relabeled like R
            demo_fn = lambda k: replay.sample(as_replay(c.omega), k, gc.demo_batch, tr.future_p,
                                              tr.env.compute_reward)
        b, losses = tr.update(b, key, aux_fn=aux_fn, extra_actor_loss=self.extra_loss, demo_fn=demo_fn,
                              n_demo=gc.demo_batch if gc.demo_in_batch else 0)
        return c.replace(base=b), losses

    def iteration(self, c: DemoCarry, _=None):
        TRACE_COUNT["iteration"] += 1
        b = c.base
        # the same six-way split as GoAL's iteration (key streams of earlier runs kept)
        key, k_col, k_after, _, k_store, k_upd = jax.random.split(b.key, 6)
        eps, s_T = self.base.collect_states(b, k_col)
        c = c.replace(base=self.base.store(c.base, eps, k_store))
        c, losses = self.update(c, k_upd)
        c, extra = self.after_update(c, k_after)
        c = c.replace(base=c.base.replace(key=key, iteration=c.base.iteration + 1))
        return c, {**collect_metrics(s_T), **losses, **extra}

    def after_update(self, c, key):
        """A stage after the policy's updates (goalGAIL: its discriminator's): (carry, metrics)."""
        return c, {}

    def chunk(self, c: DemoCarry):
        return self.chunk_of(c, lambda c: {"queries_used": jnp.zeros((), jnp.int32)})


def make_ddpg_demo_trainer(env, base: Trainer, demonstrator: Callable) -> DemoTrainer:
    """DDPG+Demo around ``base`` (whose config has its defaults resolved)."""
    return DemoTrainer(base, demonstrator, int(base.cfg.goal.num_demos))
