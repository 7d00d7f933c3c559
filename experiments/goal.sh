#!/usr/bin/env bash
# GoAL (bayesian | quantile | none) or the DDPG+Demo baseline, 3 seeds in one program,
# with the same settings and seeds as the task's DDPG+HER baseline in experiments/her.sh
# (the task's recipe: goaljax/recipes.py); rerun to resume, `--total_env_steps N` extends
# a finished run.
# Usage: [TAG=name] experiments/goal.sh TASK {bayesian|quantile|none|ddpg_demo} [extra flags]
# (TAG names a variant: results go to experiments/results/TASK_goal_MODE_TAG;
#  HER_RUN=dir picks the HER run the curves are drawn beside, default the task's 3-seed
#  run of experiments/her.sh: results/fetch_push_her, results/fetch_pick_place_her_s3)
set -euo pipefail
cd "$(dirname "$0")/.."
usage="usage: experiments/goal.sh TASK bayesian|quantile|none|ddpg_demo [flags]"
if [ $# -lt 2 ]; then echo "$usage" >&2; exit 2; fi
task=$1 mode=$2
shift 2
case "$task" in
  fetch_push) her_default=experiments/results/fetch_push_her ;;
  fetch_pick_place) her_default=experiments/results/fetch_pick_place_her_s3 ;;  # _her is 1 seed
  *) echo "error: no GoAL recipe for task '$task' (have: fetch_push fetch_pick_place)" >&2; exit 2 ;;
esac
case "$mode" in
  bayesian|quantile|none) algo="--algo goal --confidence $mode"; out=experiments/results/${task}_goal_$mode${TAG:+_$TAG} ;;
  ddpg_demo) algo="--algo ddpg_demo"; out=experiments/results/${task}_ddpg_demo${TAG:+_$TAG} ;;
  *) echo "error: unknown mode '$mode' (have: bayesian quantile none ddpg_demo)" >&2; exit 2 ;;
esac
if [ -f "$out/config.json" ]; then
  python -m goaljax.train --resume "$out" "$@"
else
  # shellcheck disable=SC2086
  python -m goaljax.train --task "$task" $algo --num_seeds 3 \
    --total_env_steps 2000000 --eval_every 10 --checkpoint_every 5 --logdir "$out" "$@"
fi
her=${HER_RUN:-$her_default}  # the HER baseline the curves are drawn beside
python -m goaljax.plot "$out" "$her" -o "$out/curves.png" \
  --title "$task: $mode vs DDPG+HER, 3 seeds"
