"""goalGAIL (Ding et al. 2019, "Goal-conditioned Imitation Learning"): ``--algo goalgail``.

DDPG+HER whose reward is the env's plus a goal-conditioned discriminator's, following
their public implementation (dingyiming0427/goalgail: ``sandbox/algos/gail/gail.py``,
``baselines/her/her.py``, the Pick & Place settings in
``sandbox/experiments/goals/pick_n_place/pnp.py``):

* D(o, g, o′) (``--gail_input next_obs``, their ``use_s_p``) or D(o, g, a): an MLP
  256–256 tanh with orthogonal init and a linear logit, trained with Adam on the expert's
  transitions as real and the agent's as fake with the (modified) GAN loss
  −log σ(D_real) − log(1 − σ(D_fake)) plus 10 × the gradient penalty
  mean (‖∇ₓD(x)‖ − 1)² on x = α·fake + (1−α)·real, α ~ U(0, 1) per row;
* both sides' goals HER-relabeled (``future``; their ``relabel_expert``);
* the agent's reward after relabeling r = r_env + 0.1 · clip(D-reward) (the env reward's
  weight is ``--gail_env_weight``, their goal_weight), D-reward one of
  log σ(D) (``negative``, their Pick & Place choice), −log(1 − σ(D)), D or σ(D); the TD
  targets clipped to the range those rewards give the returns (their clip was only the
  upper 1/(1−γ); with r ≤ 0 ours is tighter and equal where it binds);
* per iteration: the policy's updates (the demos' HER-relabeled transitions are the last
  ``--demo_batch`` rows of every minibatch, their ``sample_expert``), then
  ``--disc_updates`` (20) discriminator updates; ``--gail_bc`` adds the Q-filtered
  behaviour-cloning term on the demo rows (their ``her_bc`` mode).

Where we differ: D sees the inputs normalized by the agent's running normalizers (theirs
saw raw observations); the env reward keeps weight 1 by default (their Pick & Place
``gail_her`` runs set it to 0, ``--gail_env_weight 0``, and relied on early termination,
which our envs do not have); no
terminal bootstrapping cut; exploration is HER's (0.3 random, 0.2 noise; theirs 0.3,
0.15); the demos are the shipped expert's episodes toward fresh goals, like DDPG+Demo's.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from goaljax import replay
from goaljax.config import number_or_off
from goaljax.ddpg_demo import DemoTrainer
from goaljax.demos import DemoBuffer, as_replay
from goaljax.nets import gram_schmidt_orthogonal
from goaljax.trainer import Carry, Trainer, knob, scan_mean

LOG_EPS = 1e-8  # their log(· + 1e-8)


class Discriminator(nn.Module):
    """Their Discriminator: Dense(256, tanh) → Dense(256, tanh) → Dense(1), orthogonal init
    (without LAPACK: ``nets.gram_schmidt_orthogonal`` says why)."""

    hidden: int = 256

    @nn.compact
    def __call__(self, x):
        init = gram_schmidt_orthogonal(1.0)
        x = jnp.tanh(nn.Dense(self.hidden, kernel_init=init)(x))
        x = jnp.tanh(nn.Dense(self.hidden, kernel_init=init)(x))
        return nn.Dense(1, kernel_init=init)(x)[..., 0]


def gan_loss(logit_real, logit_fake):
    """tfgan's modified_discriminator_loss: −mean log σ(D_real) − mean log(1 − σ(D_fake))."""
    return jnp.mean(jax.nn.softplus(-logit_real)) + jnp.mean(jax.nn.softplus(logit_fake))


def gradient_penalty(d_apply: Callable, real, fake, alpha):
    """mean over rows of (‖∇ₓ D(x)‖₂ − 1)² at x = α·fake + (1 − α)·real (α: (B, 1))."""
    x = alpha * fake + (1.0 - alpha) * real
    grad = jax.vmap(jax.grad(lambda xi: d_apply(xi[None])[0]))(x)
    return jnp.mean((jnp.linalg.norm(grad, axis=-1) - 1.0) ** 2)


def gail_reward(logit, form: str):
    """The discriminator's reward on its logit (their get_reward forms)."""
    if form == "negative":
        return jnp.log(jax.nn.sigmoid(logit) + LOG_EPS)
    if form == "gail":
        return -jnp.log(1.0 - jax.nn.sigmoid(logit) + LOG_EPS)
    if form == "airl":
        return logit
    if form == "normalized":
        return jax.nn.sigmoid(logit)
    raise ValueError(f"unknown gail_reward {form!r}")


def shaped_reward(r_env, logit, form: str, clip, weight: float, env_weight: float):
    """The agent's reward env_weight · r_env + weight · clip(D-reward(logit)) (``clip``
    None: unclipped)."""
    dr = gail_reward(logit, form)
    if clip is not None:
        dr = jnp.clip(dr, -clip, clip)
    return env_weight * r_env + weight * dr


def reward_range(form: str, clip) -> tuple[float, float]:
    """The (lo, hi) the reward ``form`` can take, after clipping to ±``clip`` (None: none)."""
    lo, hi = {"negative": (math.log(LOG_EPS), 0.0), "gail": (0.0, -math.log(LOG_EPS)),
              "airl": (-math.inf, math.inf), "normalized": (0.0, 1.0)}[form]
    if clip is not None:
        lo, hi = max(lo, -clip), min(hi, clip)
    return lo, hi


def target_range(form: str, clip, weight: float, env_weight: float, gamma: float) -> tuple[float, float]:
    """The returns' range for r = env_weight · r_env + weight · D-reward, r_env ∈ [−1, 0]:
    TD targets are clipped to it."""
    lo, hi = reward_range(form, clip)
    r_lo, r_hi = -env_weight + weight * lo, weight * hi
    return r_lo / (1.0 - gamma), r_hi / (1.0 - gamma)


@struct.dataclass
class GAILCarry:
    base: Carry
    omega: DemoBuffer
    disc: Any  # discriminator params
    disc_opt: Any


@dataclasses.dataclass(frozen=True)
class GAILTrainer(DemoTrainer):
    """goalGAIL around the DDPG+HER ``Trainer`` (same init/chunk interface): DDPG+Demo's demo
    collection and demo rows, the discriminator's reward, and its updates."""

    disc: Discriminator = None
    disc_tx: Any = None

    @property
    def bc(self):
        return self.cfg.baselines

    @property
    def clip(self):
        return number_or_off(self.bc.gail_reward_clip, "gail_reward_clip")

    def disc_size(self) -> int:
        e = self.base.env
        third = e.observation_size if self.bc.gail_input == "next_obs" else e.action_size
        return e.observation_size + e.goal_size + third

    def init(self, key, knobs=None) -> GAILCarry:
        c = super().init(key, knobs)
        params = self.disc.init(jax.random.fold_in(key, 7), jnp.zeros((1, self.disc_size())))
        return GAILCarry(c.base, c.omega, params, self.disc_tx.init(params))

    def disc_inputs(self, b: Carry, tr: replay.Transition, key=None):
        """[o, g, o′] (or [o, g, a]) as D sees them: normalized like the networks' inputs;
        actions noised by --disc_noise when ``key`` is given (their noise_dis)."""
        no, ng = self.base.normalize_inputs(b, tr.o, tr.g)
        if self.bc.gail_input == "next_obs":
            third = self.base.normalize_inputs(b, tr.o2, tr.g)[0]
        else:
            third = tr.u
            if key is not None and self.bc.disc_noise > 0:
                third = jnp.clip(third + self.bc.disc_noise * jax.random.normal(key, third.shape), -1.0, 1.0)
        return jnp.concatenate([no, ng, third], -1)

    def reward(self, c: GAILCarry, tr: replay.Transition):
        """gail_env_weight · r_env + gail_weight · clip(D-reward) of each transition (the current D, frozen)."""
        logit = self.disc.apply(c.disc, self.disc_inputs(c.base, tr))
        return shaped_reward(tr.r, jax.lax.stop_gradient(logit), self.bc.gail_reward, self.clip,
                             self.bc.gail_weight, self.bc.gail_env_weight)

    def update(self, c: GAILCarry, key):
        tr, b, gc = self.base, c.base, self.gc
        eta = knob(b, "q_filter_eta", self.eta)
        aux_fn = lambda p, k, batch, rows: {"critic": p.critic, "demo_rows": rows, "u_demo": batch.u[rows], "eta": eta}
        demo_fn = lambda k: replay.sample(as_replay(c.omega), k, gc.demo_batch, tr.future_p, tr.env.compute_reward)
        clip = target_range(self.bc.gail_reward, self.clip, self.bc.gail_weight, self.bc.gail_env_weight, tr.gamma)
        b, losses = tr.update(b, key, aux_fn=aux_fn, extra_actor_loss=self.extra_loss if self.bc.gail_bc else None,
                              demo_fn=demo_fn, n_demo=gc.demo_batch,
                              batch_fn=lambda batch: batch._replace(r=self.reward(c, batch)), target_clip=clip)
        return c.replace(base=b), losses

    def disc_loss(self, params, real, fake, alpha):
        apply = lambda x: self.disc.apply(params, x)
        lr, lf = apply(real), apply(fake)
        gp = gradient_penalty(apply, real, fake, alpha)
        loss = gan_loss(lr, lf) + self.bc.grad_penalty * gp
        return loss, {"disc_loss": loss, "grad_penalty": gp, "d_expert": jax.nn.sigmoid(lr).mean(),
                      "d_agent": jax.nn.sigmoid(lf).mean(),
                      "gail_reward": gail_reward(lf, self.bc.gail_reward).mean()}

    def disc_update(self, c: GAILCarry, key):
        """``--disc_updates`` Adam steps: the demos' HER-relabeled transitions real, R's fake."""
        tr, b, n = self.base, c.base, self.bc.disc_batch

        def one(state, k):
            params, opt = state
            k_f, k_r, k_a, k_nf, k_nr = jax.random.split(k, 5)
            fake = replay.sample(b.buffer, k_f, n, tr.future_p, tr.env.compute_reward)
            real = replay.sample(as_replay(c.omega), k_r, n, tr.future_p, tr.env.compute_reward)
            x_f, x_r = self.disc_inputs(b, fake, k_nf), self.disc_inputs(b, real, k_nr)
            (_, m), grads = jax.value_and_grad(self.disc_loss, has_aux=True)(
                params, x_r, x_f, jax.random.uniform(k_a, (n, 1)))
            upd, opt = self.disc_tx.update(grads, opt, params)
            return (optax.apply_updates(params, upd), opt), m

        (params, opt), m = scan_mean(one, (c.disc, c.disc_opt), jax.random.split(key, self.bc.disc_updates))
        return c.replace(disc=params, disc_opt=opt), m

    def after_update(self, c: GAILCarry, key):
        """DDPG+Demo's iteration runs this after the policy's updates: the discriminator's."""
        c, m = self.disc_update(c, key)
        if not self.bc.gail_bc:  # the metrics every demo algorithm logs
            m = {**m, "imitation_loss": jnp.zeros(()), "q_filter_pass": jnp.zeros(())}
        return c, m


def make_goalgail_trainer(env, base: Trainer, demonstrator: Callable) -> GAILTrainer:
    """goalGAIL around ``base`` (whose config has its defaults resolved)."""
    b = base.cfg.baselines
    return GAILTrainer(base, demonstrator, int(base.cfg.goal.num_demos), Discriminator(b.disc_hidden),
                       optax.adam(b.disc_lr))
