env_id: bullet_envs/PlayGround-v1
physics_version: 1
algo: ppo
reward: misc
her: false
objective: right_wheel:left_wheel
preset: paper
seed: 1
total_steps: 1536000
n_envs: 3
vec_env: dummy
w_task: 0.0
w_intrinsic: 1.0
zero_goals: true
estimator_from: null
policy_from: null
eval_every: 30720
eval_episodes: 10
eval_fresh_episodes: 0
checkpoint_every: 153600
keep_checkpoints: 2
save_replay_buffer: true
replay_buffer_max_mb: 2048.0
norm_obs: true
clip_obs: 5.0
run_dir: docs/results/analyses_runs/2026-12-22/pg-wheel-s1
device: auto
engine: sb3
torch_threads: 1
intrinsic:
  alpha: 5000.0
  clip:
  - 0.0
  - 1.0
  hidden:
  - 128
  lr: 0.001
  bias_correction: false
  ema_rate: 0.01
  activation: relu
  seed: 1
algo_kwargs:
  learning_rate: 0.0003
  n_steps: 1024
  batch_size: 4096
  n_epochs: 20
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.005
  max_grad_norm: 0.5
  clip_range: 0.2
  policy_kwargs:
    net_arch:
      pi:
      - 128
      - 64
      vf:
      - 128
      - 64
    activation_fn: tanh
per: {}
