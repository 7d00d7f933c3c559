#!/usr/bin/env bash
# DDPG+HER on fetch_push, 3 seeds in one program; a long run (rerun to resume).
# 38 envs per iteration like baselines (19 workers x 2); batch 1024 because batch 256
# with one learner did not learn (experiments/results/fetch_push_her_b256).
# Usage: experiments/fetch_push_her.sh [extra flags]
set -euo pipefail
cd "$(dirname "$0")/.."
out=experiments/results/fetch_push_her
if [ -f "$out/config.json" ]; then
  python -m goaljax.train --resume "$out" "$@"
else
  python -m goaljax.train --task fetch_push --algo her --num_seeds 3 --num_envs 38 --batch_size 1024 --total_env_steps 2000000 \
    --eval_every 10 --checkpoint_every 5 --logdir "$out" "$@"
fi
python -m goaljax.plot "$out" -o "$out/curves.png" --title "fetch_push, DDPG+HER, 3 seeds"
