#!/usr/bin/env bash
# DDPG+HER on fetch_pick_place, the expert run (one seed; rerun to resume).
# Same recipe as fetch_push (38 envs per iteration, batch 1024, 40 updates per iteration).
# Usage: experiments/fetch_pick_place_her.sh [extra flags]
set -euo pipefail
cd "$(dirname "$0")/.."
out=experiments/results/fetch_pick_place_her
if [ -f "$out/config.json" ]; then
  python -m goaljax.train --resume "$out" "$@"
else
  python -m goaljax.train --task fetch_pick_place --algo her --num_seeds 1 --num_envs 38 --batch_size 1024 \
    --total_env_steps 4000000 --eval_every 10 --checkpoint_every 5 --logdir "$out" "$@"
fi
python -m goaljax.plot "$out" -o "$out/curves.png" --title "fetch_pick_place, DDPG+HER, seed 0"
