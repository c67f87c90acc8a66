#!/usr/bin/env bash
# PlayGround, PPO with the paper's navigation set-up: the MISC reward only
# (robot_pos:ball_pos, extrinsic weight 0) against PPO on the task reward, same budget.
# Metric: mean task reward per evaluation episode (eval.csv: mean_task_reward).
#   STEPS=150000 bash experiments/playground_ppo.sh [misc|task]
set -euo pipefail
STEPS=${STEPS:-150000}
SEED=${SEED:-0}
COMMON="--env bullet_envs/PlayGround-v1 --algo ppo --preset paper --steps $STEPS --eval-every 30720 --eval-episodes 10 --checkpoint-every 30720 --seed $SEED --no-progress --no-report"
GROUPS_=${*:-misc task}
for group in $GROUPS_; do
  case $group in
    misc) misc train $COMMON --reward misc --objective robot_pos:ball_pos --run-dir "pg-ppo-misc-s$SEED" ;;
    task) misc train $COMMON --reward task --run-dir "pg-ppo-task-s$SEED" ;;
    *) echo "unknown group $group" >&2; exit 2 ;;
  esac
done
