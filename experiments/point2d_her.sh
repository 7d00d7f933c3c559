#!/usr/bin/env bash
# DDPG+HER on point2d, 3 seeds in one program (rerun to resume): the point2d expert's run.
# Default recipe; point2d learns slowly with it (0.3 at 100k steps, seed 0), hence 400k.
# Usage: experiments/point2d_her.sh [extra flags]
set -euo pipefail
cd "$(dirname "$0")/.."
out=experiments/results/point2d_her
if [ -f "$out/config.json" ]; then
  python -m goaljax.train --resume "$out" "$@"
else
  python -m goaljax.train --task point2d --algo her --num_seeds 3 --total_env_steps 400000 \
    --eval_every 10 --checkpoint_every 5 --logdir "$out" "$@"
fi
python -m goaljax.plot "$out" -o "$out/curves.png" --title "point2d, DDPG+HER, 3 seeds"
