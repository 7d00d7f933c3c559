#!/usr/bin/env bash
# DDPG+HER runs per task (the runs behind the shipped experts and the HER baselines);
# rerun to resume, `--total_env_steps N` extends a finished run. Envs, batch and updates
# are the task's recipe in the library (goaljax/recipes.py, `python -m goaljax.train
# --help`); this script adds only how long, how many seeds and how often to evaluate.
# Usage: [TAG=name] experiments/her.sh TASK [extra flags]   (CHECK_ONLY=1: only check that TASK has a recipe)
# (TAG names a variant: results go to experiments/results/TASK_her_TAG)
set -euo pipefail
cd "$(dirname "$0")/.."
task=${1:?usage: experiments/her.sh TASK [flags]}
shift
big="--eval_every 10 --checkpoint_every 5"
case "$task" in
  fetch_reach) recipe="--num_seeds 3 --total_env_steps 40000 --eval_every 5" ;;
  fetch_push) recipe="--num_seeds 3 $big --total_env_steps 2000000" ;;
  fetch_pick_place) recipe="--num_seeds 1 $big --total_env_steps 4000000" ;;
  fetch_slide) recipe="--num_seeds 1 $big --total_env_steps 4000000" ;;
  hand_reach) recipe="--num_seeds 1 $big --total_env_steps 1500000" ;;
  hand_block|hand_egg|hand_pen) recipe="--num_seeds 1 $big --total_env_steps 4000000" ;;
  point2d) recipe="--num_seeds 3 --total_env_steps 400000 --eval_every 10 --checkpoint_every 5" ;;
  *) echo "error: no HER recipe for task '$task' (have: fetch_reach fetch_push fetch_pick_place fetch_slide hand_reach hand_block hand_egg hand_pen point2d)" >&2; exit 2 ;;
esac
if [ "${CHECK_ONLY:-0}" = 1 ]; then exit 0; fi
out=experiments/results/${task}_her${TAG:+_$TAG}
if [ -f "$out/config.json" ]; then
  python -m goaljax.train --resume "$out" "$@"
else
  # shellcheck disable=SC2086
  python -m goaljax.train --task "$task" --algo her $recipe --logdir "$out" "$@"
fi
python -m goaljax.plot "$out" -o "$out/curves.png" --title "$task, DDPG+HER"
