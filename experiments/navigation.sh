#!/usr/bin/env bash
# The paper's navigation comparison: PPO on bullet_envs/PlayGround-v1 with one intrinsic
# reward only (MISC, ICM or empowerment); the task reward (1 when the robot reaches the
# ball) is only evaluated. Same budget for every run; seeds interleaved so that a partial
# sweep still has every method.
#   STEPS=150000 SEEDS="0 1 2" bash experiments/navigation.sh
# Env: RUNS (default runs/navigation), STEPS (default 150000), SEEDS (default "0 1 2"),
# METHODS (default "misc icm empowerment"), EVAL_EVERY (default 15360 env steps; the
# paper's budget of 1,536,000 steps is best run with 30720, one evaluation every 10 PPO
# iterations).
set -euo pipefail
RUNS=${RUNS:-runs/navigation}
STEPS=${STEPS:-150000}
SEEDS=${SEEDS:-0 1 2}
METHODS=${METHODS:-misc icm empowerment}
EVAL_EVERY=${EVAL_EVERY:-15360}
export OMP_NUM_THREADS=1
mkdir -p "$RUNS"
# empowerment on the goal state only, I(A; S^g), as in the paper's comparison
cat > "$RUNS/empowerment.yaml" <<YAML
mi: {state: ball_pos}
YAML
for seed in $SEEDS; do
  for method in $METHODS; do
    extra=()
    if [[ $method == empowerment ]]; then extra+=(--config "$RUNS/empowerment.yaml"); fi
    misc train --env bullet_envs/PlayGround-v1 --algo ppo --preset paper --reward "$method" \
        --seed "$seed" --steps "$STEPS" --eval-every "$EVAL_EVERY" --eval-episodes 10 \
        --run-dir "$RUNS/nav-$method-s$seed" --no-progress --no-report "${extra[@]}"
  done
done
