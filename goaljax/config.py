"""Frozen config dataclasses: one source of truth for defaults, validation and the CLI.

Every field has a ``help`` string in its metadata; ``goaljax.cli`` turns the fields
into ``--flags`` with the defaults shown in ``--help``.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Optional

ALGOS = ("goal", "her", "ddpg", "ddpg_demo", "goalgail", "dqfd")
GAIL_REWARDS = ("negative", "gail", "airl", "normalized")
GAIL_INPUTS = ("next_obs", "action")
CONFIDENCES = ("bayesian", "quantile", "none")
QUERY_RULES = ("absolute", "recent_quantile", "paced")
QUERY_SCORES = ("raw", "relative")
Q_FILTER_FORMS = ("text", "printed")  # the Q-filter's margin: added (Sec. 4.1's words) or subtracted (its formula)
# numeric settings that act inside the compiled graph only, so one program can run several
# values of them side by side with the seeds (--grid); the algorithms that read them
BATCHABLE = {"lambda2": ("goal",), "q_filter_eta": ("goal", "ddpg_demo", "goalgail"),
             "query_threshold": ("goal",), "demo_noise_prob": ("goal", "ddpg_demo", "goalgail", "dqfd"),
             "demo_noise_std": ("goal", "ddpg_demo", "goalgail", "dqfd"),
             # shapes are sized by the grid's largest value, each member masked to its own
             "query_budget": ("goal",), "relabel_window": ("goal",)}
WHOLE = ("query_budget",)  # batchable settings that take whole numbers
GOAL_SPLITS = ("none", "x")


MPC_TASKS = ("hand_block", "hand_egg", "hand_pen")  # what goaljax.mpc plans (--expert mpc)


def _f(default, help: str, **kw):
    return field(default=default, metadata={"help": help, **kw})


@dataclass(frozen=True)
class EnvConfig:
    task: str = _f("fetch_reach", "task name (goaljax.envs.list_tasks())")
    physics: str = _f("auto", "physics backend: auto (native on CPU, mjx on GPU/TPU), mjx, native")
    model: Optional[str] = _f(None, "model variant: reference or pruned (default: reference on native, pruned on mjx)")
    num_envs: Optional[int] = _f(None, "parallel envs per seed; one episode each per iteration (default: the "
                                       "task's recipe; given alone, --n_batches scales with it)", recipe=True)
    num_threads: int = _f(0, "native backend thread pool size (0: all CPUs)")
    goal_split: str = _f("none", "x: train only on goals below the median of the goal distribution's first "
                                 "coordinate and evaluate on those and, as success_unseen, on the other half "
                                 "(paper Table 5); none: every goal")


@dataclass(frozen=True)
class DDPGConfig:
    hidden: int = _f(256, "hidden units per layer (actor and critic)")
    layers: int = _f(3, "hidden layers; weight layers = layers + 1 (paper: 4 weight layers)")
    actor_lr: float = _f(1e-3, "Adam learning rate of the actor (pi_lr)")
    critic_lr: float = _f(1e-3, "Adam learning rate of the critic (Q_lr)")
    lr_decay_steps: int = _f(0, "env steps per seed over which both learning rates fall linearly to "
                                "--lr_final times their value, then stay there (0: constant rates)")
    lr_final: float = _f(0.1, "with --lr_decay_steps: the learning rates' final fraction, in (0, 1]")
    batch_size: Optional[int] = _f(None, "minibatch size of each DDPG update (default: the task's recipe)",
                                   recipe=True)
    n_batches: Optional[int] = _f(None, "DDPG updates per iteration of num_envs x H env steps (default: the "
                                        "task's recipe, scaled by num_envs / the recipe's num_envs so that updates "
                                        "per env step stay the recipe's)", recipe=True)
    polyak: float = _f(0.95, "target networks: target <- polyak*target + (1-polyak)*main, once per iteration")
    action_l2: float = _f(1.0, "L2 penalty on the actor's (scaled) actions")
    gamma: Optional[float] = _f(None, "discount (default 1 - 1/H)")
    replay_k: int = _f(4, "HER 'future' ratio k: relabel probability 1 - 1/(1+k) (every algo but ddpg)")
    buffer_episodes: int = _f(20_000, "replay capacity in whole episodes (1e6 transitions at H=50)")
    random_eps: Optional[float] = _f(None, "probability of a uniformly random exploration action "
                                           "(default 0.3; ddpg_demo 0.1, baselines' demo mode)")
    noise_eps: Optional[float] = _f(None, "std of the Gaussian exploration noise, times max action "
                                          "(default 0.2; ddpg_demo 0.1, baselines' demo mode)")
    clip_obs: float = _f(200.0, "observations and goals are clipped to +-clip_obs before normalizing")
    norm_clip: float = _f(5.0, "normalized inputs are clipped to +-norm_clip")
    norm_eps: float = _f(0.01, "minimum std of the running normalizer")


@dataclass(frozen=True)
class RunConfig:
    algo: str = _f("goal", "algorithm: goal (GoAL), her (DDPG+HER), ddpg (no relabeling), "
                           "ddpg_demo (DDPG+HER+demos, Nair et al.), goalgail (goal-conditioned GAIL + HER, "
                           "Ding et al.), dqfd (DQfD with DDPG: DDPGfD, Vecerik et al.)")
    total_env_steps: int = _f(200_000, "training env steps per seed")
    seed: int = _f(0, "first seed; seeds are seed .. seed+num_seeds-1")
    num_seeds: int = _f(1, "seeds run together in ONE program (vmap)")
    grid: Optional[str] = _f(None, "values of numeric settings run side by side with the seeds in the same program, "
                                   "e.g. 'lambda2=0.3,3;q_filter_eta=0,0.015' (every combination x every seed; "
                                   "metrics rows name them): lambda2, q_filter_eta, query_threshold, "
                                   "demo_noise_prob, demo_noise_std, query_budget, relabel_window")
    devices: str = _f("1", "devices the seeds are sharded over: N or all (num_seeds divisible by N); with "
                           "--num_processes > 1, all (every process's devices); a resume may change it")
    coordinator: Optional[str] = _f(None, "HOST:PORT of process 0, to run one program over several processes "
                                          "(jax.distributed); each process gets the same flags and its "
                                          "--process_id")
    num_processes: int = _f(1, "processes in a --coordinator run")
    process_id: int = _f(0, "this process's index in a --coordinator run (0 writes the logs)")
    coordinator_timeout: float = _f(60.0, "seconds to wait for every process to reach the coordinator")
    eval_every: int = _f(5, "iterations between evaluations (one compiled chunk)")
    eval_episodes: int = _f(100, "deterministic evaluation episodes on fresh goals")
    checkpoint_every: int = _f(1, "chunks between checkpoints")
    keep_checkpoints: int = _f(3, "checkpoints kept")
    keep_best: int = _f(3, "per seed, policy snapshots (actor + normalizers, ~0.5 MB) of its best evaluations "
                           "kept in LOGDIR/best, for expert export --step best (0: none)")
    stop_success: Optional[str] = _f(None, "stop early once every seed's evaluation success has been >= this "
                                           "in each of its last --stop_evals evaluations (a number in [0, 1], "
                                           "or off); a checkpoint is written there; --resume may change it")
    stop_evals: int = _f(3, "evaluations in a row that --stop_success asks of every seed")
    time_limit: Optional[float] = _f(None, "seconds: stop, with a checkpoint, after the first chunk that ends "
                                           "past this much time in this sitting (--resume goes on); "
                                           "a resume does not inherit it")
    max_physics_fault_rate: float = _f(0.01, "stop the run when, in a chunk, more than this fraction of the "
                                             "collected episodes had a physics fault (MuJoCo reset the "
                                             "simulation: bad qpos/qvel/qacc; 1: never stop)")
    logdir: Optional[str] = _f(None, "output directory (default runs/<task>-<algo>-<seed>)")
    resume: Optional[str] = _f(None, "continue the run in this log dir from its last readable checkpoint")
    resume_step: Optional[int] = _f(None, "with --resume: continue from this checkpoint (a chunk number) "
                                          "instead of the last; the newer ones are set aside, not deleted")


@dataclass(frozen=True)
class GoalConfig:
    expert: Optional[str] = _f(None, "demonstrator: shipped (the package's expert for the task), scripted, mpc (the "
                                     "model-predictive planner of goaljax.mpc: hand_block, hand_egg, hand_pen, GoAL's "
                                     "queries only), or a PATH (default: mpc for GoAL on those three tasks, whose "
                                     "network experts are weak; shipped otherwise)")
    confidence: str = _f("bayesian", "imitator confidence: bayesian (MC dropout, Eq. 6), quantile (Eqs. 4-5), "
                                     "none (query failed episodes at random)")
    num_dropout_masks: int = _f(500, "dropout masks D for bayesian confidence (paper: 500; grid 100/500/1000)")
    dropout: float = _f(0.1, "imitator dropout probability, before every weight layer")
    imitator_train_dropout: Optional[float] = _f(None, "dropout while the imitator is fitted (default: --dropout "
                                                       "for bayesian, as MC dropout needs; 0 for quantile and none)")
    query_budget: Optional[int] = _f(None, "queries per run (default: the task's recipe)", recipe=True)
    query_threshold: Optional[float] = _f(None, "t_qry: query when C >= t_qry (default 0, docs/goal.md; "
                                                "paper: Fetch 0.32/0.43, Hand 0.58/0.27 on an unstated scale)")
    query_rule: str = _f("absolute", "when to query: absolute (C >= --query_threshold, the paper's rule), "
                                     "recent_quantile (C >= the --query_quantile quantile of the last "
                                     "--query_window scores: the same meaning on every task and stage) or "
                                     "paced (the budget on a schedule over --query_spread env steps, the "
                                     "most uncertain recent failures queried as it falls due)")
    query_quantile: float = _f(0.8, "recent_quantile: query episodes whose C is at or above this quantile of "
                                    "recent scores (0.8: the most uncertain fifth)")
    query_spread: Optional[int] = _f(None, "paced: env steps per seed over which the budget is spent on a schedule "
                                           "(default: half of --total_env_steps); each iteration queries the "
                                           "failures whose C clears the quantile of recent scores that passes, on "
                                           "average, the queries due by the schedule")
    query_score: Optional[str] = _f(None, "C as measured (raw) or relative: divided by the imitator's mean c on "
                                          "64 examples of its own demos in Omega, so that fine-tuning, which "
                                          "lowers c everywhere, does not shift the scale the recent scores set "
                                          "(default: relative with paced, raw otherwise; none is always raw)")
    query_window: Optional[int] = _f(None, "recent_quantile, paced: scores of failed episodes remembered, a ring "
                                           "(default: 256 recent_quantile, 1024 paced)")
    query_candidates: Optional[int] = _f(None, "failed episodes scored per iteration (picked at random; 0: all of "
                                               "them; default: 2 with the absolute rule, 16 with the others: scoring 16 of "
                                               "fetch_push's 38 costs ~11 percent of an iteration, all 38 ~23 percent)")
    max_queries_per_iter: int = _f(1, "queries per iteration at most (highest C first)")
    score_steps: int = _f(10, "evenly spaced steps per episode whose confidence is averaged (0: all H)")
    relabel_window: float = _f(0.5, "expert relabeling window N as a fraction of H (paper: 0.5)")
    imitator_hidden: int = _f(256, "imitator hidden units")
    imitator_layers: int = _f(3, "imitator hidden layers (weight layers = layers + 1)")
    imitator_lr: float = _f(1e-3, "imitator Adam learning rate")
    imitator_batch: int = _f(256, "imitator minibatch")
    imitator_epochs: int = _f(50, "epochs of Omega owed per new demonstration")
    imitator_steps: int = _f(40, "imitator steps per iteration while epochs are owed (static cost; none once no seed owes)")
    q_filter_eta: Optional[str] = _f(None, "Q-filter margin eta, or off (default: goal 0.015, Sec. 5.4.2; "
                                           "ddpg_demo 0, Nair et al.'s plain Q(s,a_D) > Q(s,pi))")
    q_filter_form: str = _f("printed", "the Q-filter's margin: printed keeps a demo row iff "
                                       "Q(s,a_D) > Q(s,pi) - eta|Q(s,pi)| (Sec. 4.1's formula: only rows where the "
                                       "policy is significantly better are dropped); text iff "
                                       "Q(s,a_D) > Q(s,pi) + eta|Q(s,pi)| (its words: the demo must be "
                                       "significantly better; the default before)")
    lambda2: float = _f(3.0, "weight of L_e against our unit-weight DDPG actor loss: the paper's 0.003 "
                             "on baselines' demo-mode scale (RL term x 0.001); 0.003 here is the literal value")
    lambda2_decay: float = _f(0.98, "lambda2 is multiplied by this every lambda2_every episodes")
    lambda2_every: int = _f(500, "episodes between lambda2 decays")
    pgs: bool = _f(True, "prioritized goal sampling (Eq. 7)")
    demo_noise_prob: float = _f(0.0, "imperfect demonstrator: probability rho of noising an action (Sec. 5.4.4)")
    demo_noise_std: float = _f(0.03, "imperfect demonstrator: noise std sigma")
    num_demos: Optional[int] = _f(None, "ddpg_demo, goalgail, dqfd: demonstrations collected up front (default: the task's "
                                         "recipe)", recipe=True)
    demos: Optional[str] = _f(None, "a demo file (python -m goaljax.teach record): ddpg_demo, goalgail and dqfd "
                                    "replay its episodes instead of collecting --num_demos from the expert; goal "
                                    "starts Omega with them (its queries still go to --expert)")
    demo_batch: int = _f(128, "ddpg_demo, goalgail: demo rows per update (baselines demo_batch_size; dqfd's "
                              "prioritized replay sets its own share)")
    demo_in_batch: Optional[bool] = _f(None, "ddpg_demo: the demo rows (HER-relabeled) are part of every DDPG "
                                             "minibatch, critic included, as in baselines (default); "
                                             "--no-demo_in_batch: they feed the BC loss only, "
                                             "relabeled in Omega's window")
    goal_demo_rows: int = _f(0, "goal: the last N rows of every DDPG minibatch are HER-relabeled transitions of "
                                "the queried demos in Omega (critic and L_e see them), like ddpg_demo's demo "
                                "rows; 0: the paper's GoAL, demos train the imitator only")
    bc_weight: float = _f(7.8, "ddpg_demo (and goalgail --gail_bc): weight of the summed BC loss relative to the mean Q loss "
                               "(baselines aux_loss_weight / prm_loss_weight = 0.0078 / 0.001)")


@dataclass(frozen=True)
class BaselinesConfig:
    """goalGAIL's and DQfD's own settings (their demos: --num_demos, --demo_batch, --expert)."""

    gail_weight: float = _f(0.1, "goalgail: r = gail_env_weight * r_env + gail_weight * (the discriminator's reward) "
                                 "(their 0.1)")
    gail_env_weight: float = _f(1.0, "goalgail: the env reward's weight in r (their goal_weight; their Pick & Place "
                                     "gail_her runs: 0, with early termination)")
    gail_reward: str = _f("negative", "goalgail: the discriminator's reward on its logit D: negative log sigmoid(D) "
                                      "(their Pick & Place), gail -log(1 - sigmoid(D)), airl D, normalized sigmoid(D)")
    gail_input: str = _f("next_obs", "goalgail: what the discriminator sees beside (o, g): next_obs (o', their "
                                     "Pick & Place setting) or action")
    gail_reward_clip: str = _f("off", "goalgail: clip the discriminator's reward to +-this (their dis_bound), or off")
    disc_updates: int = _f(20, "goalgail: discriminator updates per iteration, after the policy's (their n_batches_dis)")
    disc_batch: int = _f(256, "goalgail: agent and expert transitions per discriminator update (each)")
    disc_noise: float = _f(0.15, "goalgail, --gail_input action: std of the Gaussian noise on both sides' actions "
                                 "before the discriminator (their noise_dis)")
    disc_lr: float = _f(1e-3, "goalgail: discriminator Adam learning rate")
    disc_hidden: int = _f(256, "goalgail: discriminator hidden units (2 tanh layers, as theirs)")
    grad_penalty: float = _f(10.0, "goalgail: gradient penalty weight on interpolates of expert and agent inputs")
    gail_bc: bool = _f(False, "goalgail: add the Q-filtered behaviour-cloning term on the demo rows (their her_bc "
                              "mode; --bc_weight, --q_filter_eta)")
    nstep: int = _f(10, "dqfd: n of the n-step return beside the 1-step target (DQfD: 10)")
    nstep_weight: float = _f(1.0, "dqfd: weight of the n-step TD loss (DQfD lambda1)")
    supervised_weight: float = _f(7.8, "dqfd: weight of the supervised term on demo actions, the sum of "
                                       "||pi(s) - a_D||^2 over the minibatch's demo rows (DQfD's lambda2; ddpg_demo's "
                                       "--bc_weight scale)")
    l2_weight: float = _f(1e-5, "dqfd: L2 regularization of actor and critic weights (DQfD lambda3)")
    pretrain_updates: int = _f(1000, "dqfd: updates on the demos alone before the first interaction")
    per_alpha: float = _f(0.4, "dqfd: prioritized replay exponent alpha (DQfD 0.4)")
    per_beta: float = _f(0.6, "dqfd: importance-sampling exponent beta at the start, annealed to 1 over the run")
    per_eps: float = _f(0.001, "dqfd: priority bonus of agent transitions (DQfD epsilon_a)")
    per_demo_eps: float = _f(1.0, "dqfd: priority bonus of demo transitions (DQfD epsilon_d)")


@dataclass(frozen=True)
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    ddpg: DDPGConfig = field(default_factory=DDPGConfig)
    run: RunConfig = field(default_factory=RunConfig)
    goal: GoalConfig = field(default_factory=GoalConfig)
    baselines: BaselinesConfig = field(default_factory=BaselinesConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "Config":
        """From a saved config.json. A run saved before a setting existed gets the value
        it actually ran with (LEGACY), not today's default, so a resume continues it."""
        goal = {**LEGACY_GOAL, **d.get("goal", {})}
        return Config(EnvConfig(**d["env"]), DDPGConfig(**d["ddpg"]), RunConfig(**d["run"]), GoalConfig(**goal),
                      BaselinesConfig(**d.get("baselines", {})))


# what runs saved before these settings existed (or changed default) did
LEGACY_GOAL = {"demo_in_batch": False, "q_filter_form": "text"}


# Query threshold on OUR confidence scale (docs/goal.md, "Query threshold"): the paper's
# values (Fetch 0.32 bayesian / 0.43 quantile, Hand 0.58 / 0.27) are on an unstated scale
# and are selectable with --query_threshold. Measured on fetch_push, C of failed episodes
# rises over training (~0.015 -> ~0.04) as the imitator is fine-tuned, so a fixed t_qry > 0
# postpones queries rather than selects them: 0 for every task and confidence.
QUERY_THRESHOLD = 0.0


def resolve_defaults(cfg: Config) -> Config:
    """``cfg`` with every field left None filled in: the one place defaults that depend
    on the algorithm or the task are decided, so ``config.json`` records what ran.

    DDPG+Demo follows baselines' demo mode (docs/goal.md): random_eps = noise_eps = 0.1,
    the demo rows inside every minibatch, and Nair et al.'s Q-filter without a margin;
    everything else gets baselines' HER values and GoAL's η = 0.015 (Sec. 5.4.2). Envs,
    batch, updates, query budget and demo count are the task's recipe
    (``goaljax.recipes``; the updates scaled with a given ``num_envs``), γ = 1 − 1/H.
    Idempotent."""
    from goaljax.envs import task as task_of
    from goaljax.recipes import recipe, scaled_updates

    demo = cfg.run.algo == "ddpg_demo"
    e, d, g = cfg.env, cfg.ddpg, cfg.goal
    t, r = task_of(e.task), recipe(e.task)
    pick = lambda v, default: default if v is None else v
    e = dataclasses.replace(e, num_envs=pick(e.num_envs, r["num_envs"]))
    d = dataclasses.replace(d, random_eps=pick(d.random_eps, 0.1 if demo else 0.3),
                            noise_eps=pick(d.noise_eps, 0.1 if demo else 0.2),
                            gamma=pick(d.gamma, 1.0 - 1.0 / t.episode_length),
                            batch_size=pick(d.batch_size, r["batch_size"]),
                            n_batches=pick(d.n_batches, scaled_updates(r, e.num_envs)))
    nair = cfg.run.algo in ("ddpg_demo", "goalgail")  # Nair et al.'s Q-filter on a BC term
    g = dataclasses.replace(g, q_filter_eta=pick(g.q_filter_eta, "0" if nair else "0.015"),
                            demo_in_batch=pick(g.demo_in_batch, True),
                            query_budget=pick(g.query_budget, r["query_budget"]),
                            query_threshold=pick(g.query_threshold, QUERY_THRESHOLD),
                            query_window=pick(g.query_window, 1024 if g.query_rule == "paced" else 256),
                            query_score=pick(g.query_score, "relative" if g.query_rule == "paced" else "raw"),
                            query_candidates=pick(g.query_candidates, 2 if g.query_rule == "absolute" else 16),
                            query_spread=pick(g.query_spread, max(cfg.run.total_env_steps // 2, 1)),
                            imitator_train_dropout=pick(g.imitator_train_dropout,
                                                        g.dropout if g.confidence == "bayesian" else 0.0),
                            num_demos=pick(g.num_demos, demo_file_count(g.demos) or r["num_demos"]))
    # the hand manipulation experts succeed 0.002-0.066 (docs/experts.md); the planner 0.14-0.26
    mpc = cfg.run.algo == "goal" and e.task in MPC_TASKS
    g = dataclasses.replace(g, expert=pick(g.expert, "mpc" if mpc else "shipped"))
    return dataclasses.replace(cfg, env=e, ddpg=d, goal=g)


def update_ratio(cfg: Config, episode_length: int) -> dict:
    """The update-to-data ratio of a resolved config, and its task recipe's."""
    from goaljax.recipes import recipe

    r = recipe(cfg.env.task)
    per = lambda n, envs, batch: {"updates_per_1000_env_steps": round(1000 * n / (envs * episode_length), 3),
                                  "samples_per_env_step": round(n * batch / (envs * episode_length), 3)}
    return {**per(cfg.ddpg.n_batches, cfg.env.num_envs, cfg.ddpg.batch_size),
            "recipe": per(r["n_batches"], r["num_envs"], r["batch_size"])}


class ConfigError(ValueError):
    """A bad setting; the message is one line naming the problem and what is accepted."""


def number_or_off(v, flag: str, hi: float = float("inf")) -> Optional[float]:
    """A "number or off" setting: None for off (or unset), else a float in [0, hi];
    anything else is a ConfigError naming ``--flag`` and what it accepts."""
    if v is None or str(v).lower() == "off":
        return None
    try:
        x = float(v)
    except ValueError:
        x = -1.0
    if not 0 <= x <= hi:
        what = "a number >= 0" if hi == float("inf") else f"a number in [0, {hi:g}]"
        raise ConfigError(f"--{flag} must be {what} or 'off', got {v!r}")
    return x


def stop_threshold(r: RunConfig) -> Optional[float]:
    """--stop_success as a number, or None when early stopping is off."""
    return number_or_off(r.stop_success, "stop_success", hi=1.0)


def parse_grid(spec: Optional[str]) -> list[tuple[str, list[float]]]:
    """``--grid`` as [(flag, [values])] (ConfigError naming the problem and what is accepted)."""
    if spec is None:
        return []
    out = []
    for part in spec.split(";"):
        name, eq, vals = part.strip().partition("=")
        name = name.strip()
        if not eq or not name or not vals.strip():
            raise ConfigError(f"--grid must be FLAG=V1,V2[;FLAG=...], got {spec!r}")
        if name not in BATCHABLE:
            raise ConfigError(f"--grid: {name} cannot be batched (it is not a number read only inside the "
                              f"compiled graph); batchable: {', '.join(BATCHABLE)}")
        if name in dict(out):
            raise ConfigError(f"--grid: {name} given twice")
        try:
            values = [float(v) for v in vals.split(",")]
        except ValueError:
            raise ConfigError(f"--grid: {name} takes numbers, got {vals!r}")
        if len(set(values)) < len(values):
            raise ConfigError(f"--grid: {name} has a value twice ({vals})")
        out.append((name, values))
    return out


def grid_members(cfg: Config) -> list[dict]:
    """Every combination of ``--grid`` values (the first flag varying slowest), [{}] without a grid."""
    import itertools

    g = parse_grid(cfg.run.grid)
    return [dict(zip([k for k, _ in g], vs)) for vs in itertools.product(*(v for _, v in g))]


def check_positive(values: dict) -> None:
    for k, v in values.items():
        if v <= 0:
            raise ConfigError(f"--{k} must be positive, got {v}")


def check_nonneg(values: dict) -> None:
    for k, v in values.items():
        if v < 0:
            raise ConfigError(f"--{k} must be >= 0, got {v}")


def validate(cfg: Config) -> Config:
    """Check every setting (one-line ConfigError on the first bad one); returns ``cfg``
    with its defaults resolved (``resolve_defaults``)."""
    from goaljax.envs import MODELS, PHYSICS, list_tasks

    if cfg.env.task not in list_tasks():
        raise ConfigError(f"unknown task {cfg.env.task!r}; valid: {', '.join(list_tasks())}")
    if cfg.run.algo not in ALGOS:
        raise ConfigError(f"unknown algo {cfg.run.algo!r}; valid: {', '.join(ALGOS)}")
    cfg = resolve_defaults(cfg)
    e, d, r = cfg.env, cfg.ddpg, cfg.run
    if e.physics not in PHYSICS:
        raise ConfigError(f"unknown physics {e.physics!r}; valid: {', '.join(PHYSICS)}")
    if e.model is not None and e.model not in MODELS:
        raise ConfigError(f"unknown model {e.model!r}; valid: {', '.join(MODELS)}")
    positive = {
        "num_envs": e.num_envs, "total_env_steps": r.total_env_steps, "num_seeds": r.num_seeds,
        "eval_every": r.eval_every, "eval_episodes": r.eval_episodes, "checkpoint_every": r.checkpoint_every,
        "keep_checkpoints": r.keep_checkpoints, "stop_evals": r.stop_evals, "hidden": d.hidden, "layers": d.layers,
        "batch_size": d.batch_size, "buffer_episodes": d.buffer_episodes,
    }
    check_positive(positive)
    nonneg = {"n_batches": d.n_batches, "replay_k": d.replay_k, "num_threads": e.num_threads,
              "action_l2": d.action_l2, "seed": r.seed, "keep_best": r.keep_best, "lr_decay_steps": d.lr_decay_steps}
    check_nonneg(nonneg)
    for k in ("actor_lr", "critic_lr", "clip_obs", "norm_clip", "norm_eps"):
        if not getattr(d, k) > 0:
            raise ConfigError(f"--{k} must be positive, got {getattr(d, k)}")
    for k in ("polyak", "random_eps"):
        if not 0 <= getattr(d, k) <= 1:
            raise ConfigError(f"--{k} must be in [0, 1], got {getattr(d, k)}")
    if not 0 < d.lr_final <= 1:
        raise ConfigError(f"--lr_final must be in (0, 1], got {d.lr_final}")
    if d.noise_eps < 0:
        raise ConfigError(f"--noise_eps must be >= 0, got {d.noise_eps}")
    stop_threshold(r)  # raises on a bad --stop_success
    if r.num_processes < 1:
        raise ConfigError(f"--num_processes must be positive, got {r.num_processes}")
    if (r.coordinator is None) == (r.num_processes > 1):
        raise ConfigError("--coordinator HOST:PORT and --num_processes P > 1 go together"
                          + (f" (got --num_processes {r.num_processes} without --coordinator)"
                             if r.coordinator is None else f" (got --coordinator {r.coordinator} with one process)"))
    if r.coordinator is not None:
        host, _, port = r.coordinator.rpartition(":")
        if not host or not port.isdigit():
            raise ConfigError(f"--coordinator must be HOST:PORT, got {r.coordinator!r}")
        if not 0 <= r.process_id < r.num_processes:
            raise ConfigError(f"--process_id must be in [0, {r.num_processes}), got {r.process_id}")
        if not r.coordinator_timeout > 0:
            raise ConfigError(f"--coordinator_timeout must be positive, got {r.coordinator_timeout}")
    if e.goal_split not in GOAL_SPLITS:
        raise ConfigError(f"unknown goal_split {e.goal_split!r}; valid: {', '.join(GOAL_SPLITS)}")
    if not 0 <= r.max_physics_fault_rate <= 1:
        raise ConfigError(f"--max_physics_fault_rate must be in [0, 1], got {r.max_physics_fault_rate}")
    if r.resume_step is not None and r.resume is None:
        raise ConfigError(f"--resume_step {r.resume_step} needs --resume DIR")
    if r.time_limit is not None and not r.time_limit > 0:
        raise ConfigError(f"--time_limit must be positive (seconds), got {r.time_limit}")
    if not 0 < d.gamma < 1:
        raise ConfigError(f"--gamma must be in (0, 1), got {d.gamma}")
    validate_goal(cfg)
    validate_baselines(cfg)
    for name, values in parse_grid(r.grid):
        if r.algo not in BATCHABLE[name]:
            raise ConfigError(f"--grid: {name} is not used by --algo {r.algo} (used by: {', '.join(BATCHABLE[name])})")
        if name == "q_filter_eta" and number_or_off(cfg.goal.q_filter_eta, "q_filter_eta") is None:
            raise ConfigError("--grid q_filter_eta=...: the Q-filter is off (--q_filter_eta off); drop one of them")
        for v in values:  # each value as the flag itself would be checked
            if name in WHOLE and v != int(v):
                raise ConfigError(f"--grid: {name} takes whole numbers, got {v:g}")
            v = str(v) if name == "q_filter_eta" else int(v) if name in WHOLE else v
            one = dataclasses.replace(cfg.goal, **{name: v})
            validate_goal(dataclasses.replace(cfg, goal=one))
    return cfg


def validate_baselines(cfg: Config) -> None:
    b = cfg.baselines
    if b.gail_reward not in GAIL_REWARDS:
        raise ConfigError(f"unknown gail_reward {b.gail_reward!r}; valid: {', '.join(GAIL_REWARDS)}")
    if b.gail_input not in GAIL_INPUTS:
        raise ConfigError(f"unknown gail_input {b.gail_input!r}; valid: {', '.join(GAIL_INPUTS)}")
    number_or_off(b.gail_reward_clip, "gail_reward_clip")
    positive = {"disc_batch": b.disc_batch, "disc_hidden": b.disc_hidden, "nstep": b.nstep}
    check_positive(positive)
    if cfg.run.algo in ("goalgail", "dqfd") and cfg.goal.demo_in_batch is False:
        raise ConfigError(f"--no-demo_in_batch is ddpg_demo's option; --algo {cfg.run.algo} always replays its demos")
    nonneg = {"gail_weight": b.gail_weight, "gail_env_weight": b.gail_env_weight, "disc_updates": b.disc_updates,
              "disc_noise": b.disc_noise, "grad_penalty": b.grad_penalty, "nstep_weight": b.nstep_weight,
              "supervised_weight": b.supervised_weight, "l2_weight": b.l2_weight,
              "pretrain_updates": b.pretrain_updates, "per_alpha": b.per_alpha, "per_eps": b.per_eps,
              "per_demo_eps": b.per_demo_eps}
    check_nonneg(nonneg)
    if not b.disc_lr > 0:
        raise ConfigError(f"--disc_lr must be positive, got {b.disc_lr}")
    if not 0 <= b.per_beta <= 1:
        raise ConfigError(f"--per_beta must be in [0, 1], got {b.per_beta}")
    if cfg.run.algo == "dqfd" and b.per_eps + b.per_demo_eps <= 0:
        raise ConfigError("--per_eps and --per_demo_eps cannot both be 0 (a demo with zero TD error could never "
                          "be drawn again)")


def demo_file_count(path: Optional[str]) -> int:
    """The number of demos in a ``--demos`` file (0 without one); ConfigError if unreadable
    (its shapes are checked against the task's env when the trainer is built)."""
    if path is None:
        return 0
    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as z:
            return int(z["ok"].shape[0])
    except (OSError, ValueError, KeyError, EOFError) as e:
        why = "no such file" if not os.path.isfile(path) else f"not a demo file ({type(e).__name__})"
        raise ConfigError(f"--demos {path}: {why}")


def validate_goal(cfg: Config) -> None:
    g = cfg.goal
    if g.demos is not None:
        if cfg.run.algo not in ("goal", "ddpg_demo", "goalgail", "dqfd"):
            raise ConfigError(f"--demos is for goal, ddpg_demo, goalgail and dqfd, not --algo {cfg.run.algo}")
        n = demo_file_count(g.demos)
        if cfg.run.algo != "goal" and g.num_demos != n:
            raise ConfigError(f"--num_demos {g.num_demos}: --demos {g.demos} holds {n} demos (drop --num_demos)")
    if g.confidence not in CONFIDENCES:
        raise ConfigError(f"unknown confidence {g.confidence!r}; valid: {', '.join(CONFIDENCES)}")
    if g.query_rule not in QUERY_RULES:
        raise ConfigError(f"unknown query_rule {g.query_rule!r}; valid: {', '.join(QUERY_RULES)}")
    if g.query_score not in QUERY_SCORES:
        raise ConfigError(f"unknown query_score {g.query_score!r}; valid: {', '.join(QUERY_SCORES)}")
    if g.q_filter_form not in Q_FILTER_FORMS:
        raise ConfigError(f"unknown q_filter_form {g.q_filter_form!r}; valid: {', '.join(Q_FILTER_FORMS)}")
    if not 0 < g.query_quantile < 1:
        raise ConfigError(f"--query_quantile must be in (0, 1), got {g.query_quantile}")
    positive = {"num_dropout_masks": g.num_dropout_masks, "query_window": g.query_window,
                "query_spread": g.query_spread,
                "max_queries_per_iter": g.max_queries_per_iter, "imitator_hidden": g.imitator_hidden,
                "imitator_layers": g.imitator_layers, "imitator_batch": g.imitator_batch,
                "lambda2_every": g.lambda2_every, "demo_batch": g.demo_batch}
    check_positive(positive)
    nonneg = {"score_steps": g.score_steps, "imitator_epochs": g.imitator_epochs,
              "imitator_steps": g.imitator_steps, "lambda2": g.lambda2, "demo_noise_std": g.demo_noise_std,
              "bc_weight": g.bc_weight, "goal_demo_rows": g.goal_demo_rows, "query_budget": g.query_budget,
              "query_candidates": g.query_candidates}
    if g.num_demos <= 0:
        raise ConfigError(f"--num_demos must be positive, got {g.num_demos}")
    check_nonneg(nonneg)
    if not 0 <= g.imitator_train_dropout < 1:
        raise ConfigError(f"--imitator_train_dropout must be in [0, 1), got {g.imitator_train_dropout}")
    for k in ("dropout", "demo_noise_prob", "lambda2_decay"):
        if not 0 <= getattr(g, k) <= 1:
            raise ConfigError(f"--{k} must be in [0, 1], got {getattr(g, k)}")
    if g.dropout >= 1:
        raise ConfigError(f"--dropout must be < 1, got {g.dropout}")
    if not 0 < g.relabel_window <= 1:
        raise ConfigError(f"--relabel_window must be in (0, 1] (a fraction of H), got {g.relabel_window}")
    if not g.imitator_lr > 0:
        raise ConfigError(f"--imitator_lr must be positive, got {g.imitator_lr}")
    number_or_off(g.q_filter_eta, "q_filter_eta")
    rows = (cfg.run.algo == "ddpg_demo" and g.demo_in_batch) or cfg.run.algo == "goalgail"
    if rows and g.demo_batch >= cfg.ddpg.batch_size:
        raise ConfigError(f"--demo_batch ({g.demo_batch}) must be smaller than --batch_size ({cfg.ddpg.batch_size}): "
                          "the demo rows are part of each minibatch (or pass --no-demo_in_batch)")
    if cfg.run.algo == "goal" and g.goal_demo_rows >= cfg.ddpg.batch_size:
        raise ConfigError(f"--goal_demo_rows ({g.goal_demo_rows}) must be smaller than --batch_size "
                          f"({cfg.ddpg.batch_size}): the demo rows are part of each minibatch")
