#!/usr/bin/env bash
# FetchPush reproduction runs at the paper's schedule (preset paper: 32 envs, 40 gradient
# steps and one target update per 1,600 env steps, 4 M steps, 100 evaluation episodes per
# 80k-step epoch), one lane of runs after another; run two lanes at once on two cores.
#   bash experiments/reproduce_push.sh task 0 1 2      # DDPG with the task reward
#   bash experiments/reproduce_push.sh misc 0 1        # MISC pre-training (MI reward only)
#   bash experiments/reproduce_push.sh miscr 0 1       # task + frozen estimator of push-misc-s<seed>
#   EST_SEED=0 bash experiments/reproduce_push.sh miscr 1   # ... of push-misc-s0 for every seed
# Env: RUNS (default runs/repro), STEPS (default: the preset's 4 M), ENV (default FetchPush),
# EST_SEED (miscr: the MISC run whose estimator to use; default: the same seed).
set -euo pipefail
method=$1; shift
RUNS=${RUNS:-runs/repro}
ENV=${ENV:-bullet_envs/FetchPush-v1}
TAG=${TAG:-push}
extra=()
if [[ -n "${STEPS:-}" ]]; then extra+=(--steps "$STEPS"); fi
export OMP_NUM_THREADS=1
for seed in "$@"; do
  case $method in
    task)  args=(--reward task) ;;
    misc)  args=(--reward misc) ;;
    miscr) args=(--reward misc-r --estimator-from "$RUNS/$TAG-misc-s${EST_SEED:-$seed}") ;;
    *) echo "unknown method $method" >&2; exit 2 ;;
  esac
  misc train --env "$ENV" --algo ddpg --preset paper --seed "$seed" "${args[@]}" "${extra[@]}" \
      --run-dir "$RUNS/$TAG-$method-s$seed" --no-report
done
