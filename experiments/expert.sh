#!/usr/bin/env bash
# Train (or resume) the DDPG+HER run behind a task's expert, then export its best seed
# into the package (goaljax/experts/TASK) with a manifest and its success on 1000 goals.
# Usage: experiments/expert.sh TASK [extra training flags]
set -euo pipefail
cd "$(dirname "$0")/.."
task=${1:?usage: experiments/expert.sh TASK [flags]}
shift
case "$task" in
  fetch_reach) run=experiments/results/fetch_reach_her; train=experiments/fetch_reach_her.sh ;;
  fetch_push) run=experiments/results/fetch_push_her; train=experiments/fetch_push_her.sh ;;
  fetch_pick_place) run=experiments/results/fetch_pick_place_her; train=experiments/fetch_pick_place_her.sh ;;
  fetch_slide) run=experiments/results/fetch_slide_her; train=experiments/fetch_slide_her.sh ;;
  point2d) run=experiments/results/point2d_her; train=experiments/point2d_her.sh ;;
  *) echo "error: no expert recipe for task '$task' (have: fetch_reach fetch_push fetch_pick_place fetch_slide point2d)" >&2; exit 2 ;;
esac
if [ "${SKIP_TRAIN:-0}" != 1 ]; then "$train" "$@"; fi
python -m goaljax.expert export "$run" --out "goaljax/experts/$task" --step best --command "experiments/expert.sh $task"
