#!/usr/bin/env bash
# Train (or resume) the DDPG+HER run behind a task's expert, then export its best seed
# into the package (goaljax/experts/TASK) with a manifest and its success on 1000 goals.
# Usage: [TAG=name] experiments/expert.sh TASK [extra training flags]  (TAG: her.sh's variant run)
set -euo pipefail
cd "$(dirname "$0")/.."
task=${1:?usage: experiments/expert.sh TASK [flags]}
shift
CHECK_ONLY=1 experiments/her.sh "$task"  # the recipe list lives in her.sh only
run=experiments/results/${task}_her${TAG:+_$TAG}
if [ "${SKIP_TRAIN:-0}" != 1 ]; then experiments/her.sh "$task" "$@"; fi
# the manifest records the command as run, extra flags included (they decide the run)
python -m goaljax.expert export "$run" --out "goaljax/experts/$task" --step best --command "${TAG:+TAG=$TAG }experiments/expert.sh $task${*:+ $*}"
