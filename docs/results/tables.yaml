# The tables of docs/results/ that are re-made from exported runs.
#
#   misc tables            # (= --check) re-make each table and compare it with its doc: exit 1 and a diff per table that differs
#   misc tables --write    # rewrite the docs between the markers <!-- table: NAME --> ... <!-- /table -->
#   misc tables --list     # the registered tables
#
# Run from the repository root. Paths are relative to this file's folder (docs/results/).
# The kinds and their keys: misc/paper/tables.py (module docstring). The methods, per-run
# and per-step kinds read eval.csv only; a policy-eval table evaluates the runs' policies
# (misc eval) every time it is checked.
command: misc tables
tables:

  # ---- reproduction.md: current physics of 2026-12-18 (commit 0caa0dd, physics version 0)
  push-2026-12-18:
    doc: reproduction.md
    kind: methods
    rows:
      - {label: "DDPG, task reward", runs: "push_runs/2026-12-18/push-task-s[0-9]", paper: "11.65%"}
      - {label: "MISC pre-training", runs: "push_runs/2026-12-18/push-misc-s[0-9]"}
      - {label: "Task-r + MISC", runs: "push_runs/2026-12-18/push-miscr-s[0-9]", paper: "94.9%"}

  push-2026-12-18-miscr-seeds:
    doc: reproduction.md
    kind: per-run
    corner: env steps
    cell: "{success_rate:.0%}"
    steps: [400000, 800000, 1200000, 1600000, 2000000, 2560000, 3040000, 3520000, 4000000]
    labels: ["0.40 M", "0.80 M", "1.20 M", "1.60 M", "2.00 M", "2.56 M", "3.04 M", "3.52 M", "4.00 M"]
    rows:
      - {label: "seed 0", run: push_runs/2026-12-18/push-miscr-s0}
      - {label: "seed 1", run: push_runs/2026-12-18/push-miscr-s1}
      - {label: "seed 2", run: push_runs/2026-12-18/push-miscr-s2}

  pnp-2026-12-18:
    doc: reproduction.md
    kind: methods
    rows:
      - {label: "DDPG, task reward", runs: "pnp_runs/2026-12-18/pnp-task-s[0-9]", paper: "4.21%"}
      - {label: "MISC pre-training", runs: "pnp_runs/2026-12-18/pnp-misc-s[0-9]"}
      - {label: "Task-r + MISC", runs: "pnp_runs/2026-12-18/pnp-miscr-s[0-9]", paper: "50%"}

  # ---- reproduction.md: FetchSlide, physics of commit 2ae666d (physics version 1)
  slide-2026-12-18:
    doc: reproduction.md
    kind: methods
    rows:
      - {label: "DDPG, task reward", runs: "slide_runs/2026-12-18/slide-task-s[0-9]", paper: "- (below MISC-t, a figure)"}
      - {label: "MISC-t (PickAndPlace estimator, MI weight 0.5)", runs: "slide_runs/2026-12-18/slide-misct-s[0-9]", paper: "- (a figure)"}

  # ---- reproduction.md: older physics, session of 2026-12-16
  push-2026-12-16:
    doc: reproduction.md
    kind: methods
    rows:
      - {label: "DDPG, task reward", runs: "push_runs/push-task-s[0-9]", paper: "11.65%"}
      - {label: "MISC pre-training (MI reward only)", runs: "push_runs/push-misc-s[0-9]"}
      - {label: "Task-r + MISC (estimator of MISC seed 0)", runs: "push_runs/push-miscr-s[0-9]", paper: "94.9%"}

  push-2026-12-16-miscr-seeds:
    doc: reproduction.md
    kind: per-run
    corner: env steps
    cell: "{success_rate:.0%}"
    steps: [400000, 1200000, 2000000, 2560000, 3040000, 4000000]
    labels: ["0.4 M", "1.2 M", "2.0 M", "2.56 M", "3.04 M", "4.0 M"]
    rows:
      - {label: "seed 0", run: push_runs/push-miscr-s0}
      - {label: "seed 1", run: push_runs/push-miscr-s1}

  push-batch-size:
    doc: reproduction.md
    kind: per-step
    corner: env steps
    align: rll
    steps: [80000, 120000, 160000, 200000, 240000]
    columns:
      - {header: "batch 256: MI reward / cube path per episode (m)", run: push_runs/demo-fetchpush-misc-s0,
         cell: "{mi_reward_mean:.3f} / {object_motion:.3f}"}
      - {header: "batch 4,096: MI reward / cube path (m)", run: push_runs/push-misc-b4096-s0,
         cell: "{mi_reward_mean:.3f} / {object_motion:.3f}"}

  # ---- reproduction.md: session of 2026-12-17, PickAndPlace MISC pre-training to 2.35 M steps
  pnp-misc-2026-12-17:
    doc: reproduction.md
    kind: per-step
    corner: step
    align: rrrrr
    steps: [160000, 640000, 1120000, 1600000, 2320000]
    columns:
      - {header: "MI estimate (nats)", run: push_runs/pnp-misc-s0, cell: "{mi_estimate:.3f}"}
      - {header: "MI reward per step", run: push_runs/pnp-misc-s0, cell: "{mi_reward_mean:.3f}"}
      - {header: "cube path per training episode", run: push_runs/pnp-misc-s0, cell: "{object_motion:.3f} m"}
      - {header: "random policy's cube path", run: push_runs/pnp-misc-s0, cell: "{random_object_motion:.3f} m"}

  # A table of policy evaluations is a policy-eval entry: each check loads every run's
  # final checkpoint and evaluates it, as `misc eval RUN --episodes 100 --seed 1000000`
  # does (about 30 s of one core per PlayGround run here); nothing is cached.

  # ---- navigation.md: the final policies of the navigation comparison, 100 episodes each
  navigation-final:
    doc: navigation.md
    kind: policy-eval
    episodes: 100
    seed: 1000000
    corner: run
    rows:
      - {label: "MISC, seed 0", run: navigation_runs/2026-12-22/nav-misc-s0}
      - {label: "MISC, seed 1", run: navigation_runs/2026-12-22/nav-misc-s1}
      - {label: "MISC, seed 2", run: navigation_runs/2026-12-22/nav-misc-s2}
      - {label: "ICM, seed 0", run: navigation_runs/2026-12-22/nav-icm-s0}
      - {label: "ICM, seed 1", run: navigation_runs/2026-12-22/nav-icm-s1}
      - {label: "ICM, seed 2", run: navigation_runs/2026-12-22/nav-icm-s2}
      - {label: "empowerment, seed 0", run: navigation_runs/2026-12-22/nav-empowerment-s0}
      - {label: "empowerment, seed 1", run: navigation_runs/2026-12-22/nav-empowerment-s1}
      - {label: "empowerment, seed 2", run: navigation_runs/2026-12-22/nav-empowerment-s2}
    columns:
      - {header: "final policy: mean task reward per episode, 100 episodes (seeds 1,000,000 + i)", cell: "{mean_task_reward:.1f}"}
      - {header: "episodes ending within reach of the ball", cell: "{success_rate:.0%}"}

  # ---- analyses.md: wheel balance at the paper's budget (misc reproduce wheel-balance)
  wheel-balance-full:
    doc: analyses.md
    kind: analysis
    analysis: wheel-balance
    episodes: 20
    seed: 0
    rows:
      - {label: "MISC, right_wheel:left_wheel, seed 0, 1.5 M steps", run: analyses_runs/2026-12-22/pg-wheel-s0}
      - {label: "MISC, right_wheel:left_wheel, seed 1, 1.5 M steps", run: analyses_runs/2026-12-22/pg-wheel-s1}
      - {label: "PPO, task reward, seed 0, 1.5 M steps", run: analyses_runs/2026-12-22/pg-task-s0, role: baseline}
      - {label: "uniform random", role: random}

  # ---- analyses.md: two balls at the paper's budget (misc reproduce two-ball)
  two-ball-full:
    doc: analyses.md
    kind: analysis
    analysis: two-ball
    episodes: 20
    seed: 0
    rows:
      - {label: "MISC, robot_pos:ball_pos+blue_ball_pos, seed 0, 1.5 M steps", run: analyses_runs/2026-12-22/pg2-two-s0}
      - {label: "MISC, robot_pos:ball_pos (red only), seed 0, 1.5 M steps", run: analyses_runs/2026-12-22/pg2-one-s0, role: baseline}
      - {label: "uniform random", role: random}
