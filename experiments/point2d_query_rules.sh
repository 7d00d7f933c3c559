#!/usr/bin/env bash
# When to query, first evidence on point2d: the paper's absolute rule at our default
# (t_qry = 0, 2 candidates) against the recent-quantile rule (every failed episode scored,
# queried when its C is in the top 1-q of the last 256 scores), with bayesian confidence
# and with none (random C: random selection under the same rule for when). Defaults
# otherwise, as a new user runs them: 5 seeds in one program, 12k env steps, the scripted
# demonstrator; the quantile confidence too. Usage: experiments/point2d_query_rules.sh
set -euo pipefail
cd "$(dirname "$0")/.."
base="--task point2d --algo goal --expert scripted --num_seeds 5 --total_env_steps 12000 --eval_every 5"
run() {  # name, flags
  out=experiments/results/point2d_rule_$1
  shift
  [ -f "$out/metrics.jsonl" ] || python -m goaljax.train $base --logdir "$out" "$@"
}
run absolute_bayesian --confidence bayesian
run q80_bayesian --confidence bayesian --query_rule recent_quantile --query_candidates 0 --query_quantile 0.8
run q80_none --confidence none --query_rule recent_quantile --query_candidates 0 --query_quantile 0.8
run q95_bayesian --confidence bayesian --query_rule recent_quantile --query_candidates 0 --query_quantile 0.95
run q95_none --confidence none --query_rule recent_quantile --query_candidates 0 --query_quantile 0.95
run absolute_none --confidence none
run absolute_quantile --confidence quantile
run q80_quantile --confidence quantile --query_rule recent_quantile --query_candidates 0 --query_quantile 0.8
# one candidate: no selection at all, so bayesian and none differ only in how the imitator
# is trained (with dropout, for MC dropout, or plain)
run one_bayesian --confidence bayesian --query_candidates 1
run one_none --confidence none --query_candidates 1
run one_bayesian_p01 --confidence bayesian --query_candidates 1 --dropout 0.01  # the same, 10x less dropout
run one_none_dropout --confidence none --query_candidates 1 --imitator_train_dropout 0.1  # none, fitted as bayesian
r=experiments/results
all="$r/point2d_rule_absolute_bayesian $r/point2d_rule_absolute_quantile $r/point2d_rule_absolute_none
  $r/point2d_rule_q80_bayesian $r/point2d_rule_q80_quantile $r/point2d_rule_q80_none $r/point2d_rule_q95_bayesian
  $r/point2d_rule_q95_none $r/point2d_rule_one_bayesian $r/point2d_rule_one_none
  $r/point2d_rule_one_bayesian_p01 $r/point2d_rule_one_none_dropout"
python -m goaljax.plot $all -o $r/point2d_rule_curves.png --title "point2d: when to query, 5 seeds"
python -m goaljax.plot $r/point2d_rule_absolute_bayesian $r/point2d_rule_q80_bayesian $r/point2d_rule_q95_bayesian \
  --queries -o $r/point2d_rule_queries.png
python -m goaljax.plot $all --summary 0.8
