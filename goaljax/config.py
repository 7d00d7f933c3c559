"""Frozen config dataclasses: one source of truth for defaults, validation and the CLI.

Every field has a ``help`` string in its metadata; ``goaljax.cli`` turns the fields
into ``--flags`` with the defaults shown in ``--help``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Optional

ALGOS = ("her", "ddpg")


def _f(default, help: str, **kw):
    return field(default=default, metadata={"help": help, **kw})


@dataclass(frozen=True)
class EnvConfig:
    task: str = _f("fetch_reach", "task name (goaljax.envs.list_tasks())")
    physics: str = _f("auto", "physics backend: auto (native on CPU, mjx on GPU/TPU), mjx, native")
    model: Optional[str] = _f(None, "model variant: reference or pruned (default: reference on native, pruned on mjx)")
    num_envs: int = _f(8, "parallel envs per seed; one episode each per iteration")
    num_threads: int = _f(0, "native backend thread pool size (0: all CPUs)")


@dataclass(frozen=True)
class DDPGConfig:
    hidden: int = _f(256, "hidden units per layer (actor and critic)")
    layers: int = _f(3, "hidden layers; weight layers = layers + 1 (paper: 4 weight layers)")
    actor_lr: float = _f(1e-3, "Adam learning rate of the actor (pi_lr)")
    critic_lr: float = _f(1e-3, "Adam learning rate of the critic (Q_lr)")
    batch_size: int = _f(256, "minibatch size of each DDPG update")
    n_batches: int = _f(40, "DDPG updates per iteration: with num_envs=8 and H=50 that is "
                            "40 updates per 400 env steps (baselines: 40 per cycle)")
    polyak: float = _f(0.95, "target networks: target <- polyak*target + (1-polyak)*main, once per iteration")
    action_l2: float = _f(1.0, "L2 penalty on the actor's (scaled) actions")
    gamma: Optional[float] = _f(None, "discount (default 1 - 1/H)")
    replay_k: int = _f(4, "HER 'future' ratio k: relabel probability 1 - 1/(1+k) (--algo her only)")
    buffer_episodes: int = _f(20_000, "replay capacity in whole episodes (1e6 transitions at H=50)")
    random_eps: float = _f(0.3, "probability of a uniformly random exploration action")
    noise_eps: float = _f(0.2, "std of the Gaussian exploration noise (times max action)")
    clip_obs: float = _f(200.0, "observations and goals are clipped to +-clip_obs before normalizing")
    norm_clip: float = _f(5.0, "normalized inputs are clipped to +-norm_clip")
    norm_eps: float = _f(0.01, "minimum std of the running normalizer")


@dataclass(frozen=True)
class RunConfig:
    algo: str = _f("her", "algorithm: her (DDPG+HER) or ddpg (no relabeling)")
    total_env_steps: int = _f(200_000, "training env steps per seed")
    seed: int = _f(0, "first seed; seeds are seed .. seed+num_seeds-1")
    num_seeds: int = _f(1, "seeds run together in ONE program (vmap)")
    eval_every: int = _f(5, "iterations between evaluations (one compiled chunk)")
    eval_episodes: int = _f(100, "deterministic evaluation episodes on fresh goals")
    checkpoint_every: int = _f(1, "chunks between checkpoints")
    keep_checkpoints: int = _f(3, "checkpoints kept")
    logdir: Optional[str] = _f(None, "output directory (default runs/<task>-<algo>-<seed>)")
    resume: Optional[str] = _f(None, "continue the run in this log dir from its last checkpoint")


@dataclass(frozen=True)
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    ddpg: DDPGConfig = field(default_factory=DDPGConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "Config":
        return Config(EnvConfig(**d["env"]), DDPGConfig(**d["ddpg"]), RunConfig(**d["run"]))


class ConfigError(ValueError):
    """A bad setting; the message is one line naming the problem and what is accepted."""


def validate(cfg: Config) -> None:
    from goaljax.envs import MODELS, PHYSICS, list_tasks

    e, d, r = cfg.env, cfg.ddpg, cfg.run
    if e.task not in list_tasks():
        raise ConfigError(f"unknown task {e.task!r}; valid: {', '.join(list_tasks())}")
    if e.physics not in PHYSICS:
        raise ConfigError(f"unknown physics {e.physics!r}; valid: {', '.join(PHYSICS)}")
    if e.model is not None and e.model not in MODELS:
        raise ConfigError(f"unknown model {e.model!r}; valid: {', '.join(MODELS)}")
    if r.algo not in ALGOS:
        raise ConfigError(f"unknown algo {r.algo!r}; valid: {', '.join(ALGOS)}")
    positive = {
        "num_envs": e.num_envs, "total_env_steps": r.total_env_steps, "num_seeds": r.num_seeds,
        "eval_every": r.eval_every, "eval_episodes": r.eval_episodes, "checkpoint_every": r.checkpoint_every,
        "keep_checkpoints": r.keep_checkpoints, "hidden": d.hidden, "layers": d.layers,
        "batch_size": d.batch_size, "buffer_episodes": d.buffer_episodes,
    }
    for k, v in positive.items():
        if v <= 0:
            raise ConfigError(f"--{k} must be positive, got {v}")
    nonneg = {"n_batches": d.n_batches, "replay_k": d.replay_k, "num_threads": e.num_threads,
              "action_l2": d.action_l2, "seed": r.seed}
    for k, v in nonneg.items():
        if v < 0:
            raise ConfigError(f"--{k} must be >= 0, got {v}")
    for k in ("actor_lr", "critic_lr", "clip_obs", "norm_clip", "norm_eps"):
        if not getattr(d, k) > 0:
            raise ConfigError(f"--{k} must be positive, got {getattr(d, k)}")
    for k in ("polyak", "random_eps"):
        if not 0 <= getattr(d, k) <= 1:
            raise ConfigError(f"--{k} must be in [0, 1], got {getattr(d, k)}")
    if d.noise_eps < 0:
        raise ConfigError(f"--noise_eps must be >= 0, got {d.noise_eps}")
    if d.gamma is not None and not 0 < d.gamma < 1:
        raise ConfigError(f"--gamma must be in (0, 1), got {d.gamma}")
