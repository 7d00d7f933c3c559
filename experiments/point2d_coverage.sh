#!/usr/bin/env bash
# The paper's Fig. 6 on point2d: where GoAL's queries land with and without
# confidence-based selection. 5 seeds each (one program), 8 candidates scored per
# iteration so that the confidence has a choice, the scripted (greedy) demonstrator.
# Usage: experiments/point2d_coverage.sh
set -euo pipefail
cd "$(dirname "$0")/.."
for conf in bayesian none; do
  out=experiments/results/point2d_goal_$conf
  [ -f "$out/metrics.jsonl" ] && continue
  python -m goaljax.train --task point2d --algo goal --expert scripted --confidence "$conf" --num_seeds 5 \
    --query_candidates 8 --lambda2 1 --q_filter_eta off --total_env_steps 10000 --eval_every 5 \
    --logdir "$out"
done
python -m goaljax.plot experiments/results/point2d_goal_bayesian experiments/results/point2d_goal_none \
  --coverage -o experiments/results/point2d_coverage.png --title "point2d: queried goals (5 seeds x 20 queries)"
python -m goaljax.plot experiments/results/point2d_goal_bayesian experiments/results/point2d_goal_none \
  -o experiments/results/point2d_goal_curves.png --title "point2d GoAL, 5 seeds"
