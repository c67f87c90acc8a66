#!/usr/bin/env bash
# The paper's PlayGround analyses at its budget (500 PPO iterations of 3 x 1,024 steps =
# 1,536,000 env steps per run), PPO with one intrinsic reward only:
#   wheel  MISC on right_wheel:left_wheel (wheel balance), PlayGround-v1
#   task   PPO on the task reward (the wheel-balance baseline), PlayGround-v1
#   two    MISC on robot_pos:ball_pos+blue_ball_pos (one clipped term per ball), PlayGroundTwoBalls-v1
#   one    MISC on robot_pos:ball_pos in the same two-ball arena (the comparison for "two")
#   SEEDS="0 1 2" bash experiments/playground_analyses.sh wheel task
# Env: RUNS (default runs/analyses), STEPS (default 1536000), SEEDS (default "0"), EVAL_EVERY
# (default 30720: every 10 iterations). Resumable: a finished run is skipped by misc train's
# resume, an interrupted one continues from its checkpoint.
set -euo pipefail
RUNS=${RUNS:-runs/analyses}
STEPS=${STEPS:-1536000}
SEEDS=${SEEDS:-0}
EVAL_EVERY=${EVAL_EVERY:-30720}
export OMP_NUM_THREADS=1
GROUPS_=${*:-wheel task two one}
for seed in $SEEDS; do
  for group in $GROUPS_; do
    common=(--algo ppo --preset paper --steps "$STEPS" --seed "$seed" --eval-every "$EVAL_EVERY"
            --eval-episodes 10 --no-progress --no-report)
    case $group in
      wheel) misc train --env bullet_envs/PlayGround-v1 "${common[@]}" --reward misc \
               --objective right_wheel:left_wheel --run-dir "$RUNS/pg-wheel-s$seed" ;;
      task)  misc train --env bullet_envs/PlayGround-v1 "${common[@]}" --reward task \
               --run-dir "$RUNS/pg-task-s$seed" ;;
      two)   misc train --env bullet_envs/PlayGroundTwoBalls-v1 "${common[@]}" --reward misc \
               --objective robot_pos:ball_pos+blue_ball_pos --run-dir "$RUNS/pg2-two-s$seed" ;;
      one)   misc train --env bullet_envs/PlayGroundTwoBalls-v1 "${common[@]}" --reward misc \
               --objective robot_pos:ball_pos --run-dir "$RUNS/pg2-one-s$seed" ;;
      *) echo "unknown group $group (wheel, task, two, one)" >&2; exit 2 ;;
    esac
  done
done
