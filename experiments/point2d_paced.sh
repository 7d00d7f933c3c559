#!/usr/bin/env bash
# When to query, paced: the budget spread over --query_spread env steps (each iteration
# queries the failures whose C clears the quantile that passes, on average,
# budget x env steps per iteration / spread of them), on point2d, 5 seeds, 12k env steps,
# the scripted demonstrator. Selection is compared with one imitator: bayesian's MC
# dropout (0.1) fits the imitator with dropout, so quantile and none (random C) are fitted
# with the same dropout here (--imitator_train_dropout 0.1); the last two rows are what
# quantile and none give with their own defaults (fitted without dropout). C is relative
# (divided by the imitator's mean c on its own demos, paced's default) but for the raw row;
# none's random C is never divided.
# Usage: experiments/point2d_paced.sh
set -euo pipefail
cd "$(dirname "$0")/.."
base="--task point2d --algo goal --expert scripted --num_seeds 5 --total_env_steps 12000 --eval_every 5 --query_rule paced"
run() {  # name, flags
  out=experiments/results/point2d_paced_$1
  shift
  [ -f "$out/metrics.jsonl" ] || python -m goaljax.train $base --logdir "$out" "$@"
}
same="--imitator_train_dropout 0.1"
run bayesian --confidence bayesian
run raw_bayesian --confidence bayesian --query_score raw
run none $same --confidence none
run quantile $same --confidence quantile
# the budget spread over twice the run: about 10 queries in it, chosen later
run s24k_bayesian --confidence bayesian --query_spread 24000
run s24k_none $same --confidence none --query_spread 24000
run s24k_quantile $same --confidence quantile --query_spread 24000
run none_own --confidence none
run quantile_own --confidence quantile
r=experiments/results
all=""
for n in bayesian raw_bayesian none quantile s24k_bayesian s24k_none s24k_quantile none_own quantile_own; do all="$all $r/point2d_paced_$n"; done
python -m goaljax.plot $all -o $r/point2d_paced_curves.png --title "point2d: paced queries, 5 seeds"
python -m goaljax.plot $r/point2d_paced_bayesian $r/point2d_paced_raw_bayesian $r/point2d_paced_none $r/point2d_paced_s24k_bayesian \
  $r/point2d_paced_s24k_none --queries -o $r/point2d_paced_queries.png
python -m goaljax.plot $all --summary 0.8
