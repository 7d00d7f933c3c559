"""Per-task training recipes: the value a run gets for each recipe setting it leaves unset.

One table for the library, the CLI's ``--help``, ``experiments/*.sh`` and ``config.json``
(which records every resolved value). A task takes its own row, else its family's
(``goaljax.envs.TASKS[task].family``), else ``GENERIC``.

The update-to-data ratio is part of the recipe: ``n_batches`` DDPG updates of
``batch_size`` transitions per iteration of ``num_envs × H`` env steps. When a run sets
``--num_envs`` but not ``--n_batches``, the updates are scaled with the envs
(``n_batches = round(recipe n_batches × num_envs / recipe num_envs)``), so that updates
and sampled transitions per env step stay the recipe's; the minibatch size is kept, as
the optimization step is part of the algorithm (a 13× larger batch at 512 envs would
not be the same learner).

Sources: baselines HER (40 updates per cycle of 2 episodes on each of 19 workers, batch
256 per worker with gradients averaged, i.e. 38 episodes and 19 × 256 samples per
update): our single learner uses 38 envs and batch 1024 for every task past fetch_reach
(with batch 256 it did not learn fetch_push: docs/training.md); fetch_reach and point2d
learn with 8 envs and batch 256. Query budgets and demo counts: the paper, Sec. 5.1.
"""

from __future__ import annotations

GENERIC = {"num_envs": 8, "batch_size": 256, "n_batches": 40, "query_budget": 20, "num_demos": 128}
_BIG = {"num_envs": 38, "batch_size": 1024, "n_batches": 40}
FAMILIES = {
    "fetch": {**GENERIC, **_BIG},
    "hand": {**GENERIC, **_BIG, "query_budget": 50, "num_demos": 400},
    "point2d": dict(GENERIC),
}
TASKS = {"fetch_reach": dict(GENERIC)}  # per-task rows over the family's
KEYS = tuple(GENERIC)  # the settings a recipe decides


def recipe(task: str) -> dict:
    """The recipe of ``task``: every setting in ``KEYS``."""
    from goaljax.envs import task as task_of

    return {**FAMILIES.get(task_of(task).family, GENERIC), **TASKS.get(task, {})}


def set_recipe(task: str, **values) -> None:
    """Give ``task`` (a registered one, e.g. a user's own) its own recipe values."""
    bad = sorted(set(values) - set(KEYS))
    if bad:
        raise ValueError(f"not recipe settings: {', '.join(bad)}; recipe settings: {', '.join(KEYS)}")
    recipe(task)  # an unknown task fails here
    TASKS[task] = {**TASKS.get(task, {}), **values}


def scaled_updates(r: dict, num_envs: int) -> int:
    """``n_batches`` that keeps recipe ``r``'s updates per env step at ``num_envs`` envs."""
    return max(1, round(r["n_batches"] * num_envs / r["num_envs"]))


def table(key: str) -> str:
    """``task value`` pairs of one setting for --help (built-in tasks)."""
    from goaljax.envs import list_tasks

    return ", ".join(f"{t} {recipe(t)[key]}" for t in list_tasks())
