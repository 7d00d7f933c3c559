#!/usr/bin/env bash
# DDPG+HER on fetch_reach, 3 seeds in one program (rerun to resume); results in experiments/results/.
# Usage: experiments/fetch_reach_her.sh [extra flags]
set -euo pipefail
cd "$(dirname "$0")/.."
out=experiments/results/fetch_reach_her
if [ -f "$out/config.json" ]; then
  python -m goaljax.train --resume "$out" "$@"
else
  python -m goaljax.train --task fetch_reach --algo her --num_seeds 3 --num_envs 8 --total_env_steps 40000 \
    --eval_every 5 --logdir "$out" "$@"
fi
python -m goaljax.plot "$out" -o "$out/curves.png" --title "fetch_reach, DDPG+HER, 3 seeds"
