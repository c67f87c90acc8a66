#!/usr/bin/env bash
# FetchPush, the same step budget for every run, seeds 0..2:
#   DDPG with the task reward, DDPG + MISC-r (frozen estimator of a MISC pre-training run),
#   DDPG + HER. Paper DDPG preset throughout. Run from the directory that holds the runs.
#   STEPS=40000 MISC_RUN=push-misc-s0 bash experiments/push_comparison.sh [task|her|miscr]
set -euo pipefail
STEPS=${STEPS:-40000}
MISC_RUN=${MISC_RUN:-push-misc-s0}
SEEDS=${SEEDS:-"0 1 2"}
COMMON="--env bullet_envs/FetchPush-v1 --algo ddpg --preset paper --steps $STEPS --eval-every 10000 --eval-episodes 20 --checkpoint-every 10000 --no-progress --no-report"
GROUPS_=${*:-task her miscr}
for group in $GROUPS_; do
  for seed in $SEEDS; do
    case $group in
      task)  misc train $COMMON --reward task --seed "$seed" --run-dir "push-task-s$seed" ;;
      her)   misc train $COMMON --reward task --her --seed "$seed" --run-dir "push-her-s$seed" ;;
      miscr) misc train $COMMON --reward misc-r --estimator-from "$MISC_RUN" --seed "$seed" --run-dir "push-miscr-s$seed" ;;
      *) echo "unknown group $group" >&2; exit 2 ;;
    esac
  done
done
