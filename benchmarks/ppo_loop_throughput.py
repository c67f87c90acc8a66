"""PPO training-loop throughput on PlayGround-v1 at the paper's settings (3 envs, rollouts
of 1024 steps per env, 20 epochs on the whole rollout), in one process run:

* the env's own step rate: the 3 raw envs stepped in turn with uniform random actions
  (reset every 200 steps), measured right before and right after each training loop (the
  load of a shared machine drifts: each loop is compared with the mean of its two);
* the lean PPO engine's loop (misc.lean.ppo_trainer: rollouts, the intrinsic reward, GAE
  and updates; no evaluations or checkpoints) with its own split of the time;
* the SB3 engine's loop (misc's MISCPPO through model.learn on the envs misc.train builds:
  DummyVecEnv of Monitor/ClipObservation envs, RawTerminalObservation, FlooredVecNormalize,
  the run's episode recorder as a callback, TensorBoard logging), for the same settings.

For both loops the time spent inside the raw envs' step and reset is also measured in the
loop itself ("env share"): a figure that the drift of the machine's load does not bias.

    OMP_NUM_THREADS=1 python benchmarks/ppo_loop_throughput.py                # ~30k steps each
    OMP_NUM_THREADS=1 python benchmarks/ppo_loop_throughput.py --steps 9216 --rewards task

Each loop gets ``--steps`` env steps (rounded up to whole rollouts of 3,072). Figures depend
on what else runs on the machine.
"""
from __future__ import annotations

import argparse
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ENV = "bullet_envs/PlayGround-v1"


def _cfg(reward: str, run_dir: Path, steps: int):
    from misc.configuration.config import TrainConfig

    # empowerment as in the paper's navigation comparison: I(A; ball_pos), the goal state only
    extra = {"intrinsic": {"state": "ball_pos"}} if reward == "empowerment" else {}
    return TrainConfig(env_id=ENV, algo="ppo", reward=reward, preset="paper",
                       total_steps=steps, eval_every=0, checkpoint_every=0, device="cpu",
                       run_dir=str(run_dir), **extra).validate()


def env_rate(n_envs: int, steps: int, seed: int = 0) -> float:
    """Env steps per second of ``n_envs`` raw envs with uniform random actions."""
    import gymnasium as gym

    import bullet_envs  # noqa: F401
    from misc.lean.ppo import FlatVecEnv

    made = [gym.make(ENV) for _ in range(n_envs)]
    envs = FlatVecEnv([m.unwrapped for m in made], made[0].spec.max_episode_steps, 200.0,
                      closers=made)
    try:
        envs.reset([seed + i for i in range(n_envs)])
        rng = np.random.default_rng(seed)
        space = made[0].action_space
        t0 = time.perf_counter()
        for _ in range(steps // n_envs):
            envs.step(rng.uniform(space.low, space.high, (n_envs,) + space.shape).astype(np.float32))
        return (steps // n_envs) * n_envs / (time.perf_counter() - t0)
    finally:
        envs.close()


def time_lean(reward: str, steps: int, tmp: Path) -> Dict[str, float]:
    from misc.lean.ppo_trainer import LeanPPORun

    cfg = _cfg(reward, tmp / f"lean-{reward}", steps)
    run = LeanPPORun(cfg, progress=False)
    try:
        t0 = time.perf_counter()
        while run.step < cfg.total_steps:
            run.iteration()
        wall = time.perf_counter() - t0
        tm = run.timers
        return {"steps": run.step, "wall": wall, "rate": run.step / wall,
                "env": tm["env"] / wall, "collect_other": (tm["collect"] - tm["env"]) / wall,
                "intrinsic": tm["intrinsic"] / wall, "update": tm["update"] / wall}
    finally:
        run.close()


def time_sb3(reward: str, steps: int, tmp: Path) -> Dict[str, float]:
    from stable_baselines3.common.callbacks import BaseCallback

    from misc.run.envs import make_vec_env, normalize, probe_env
    from misc.run.intrinsic import make_intrinsic
    from misc.run.metrics import EpisodeRecorder
    from misc.sb3.build import build_model
    from misc.sb3.trainer import sb3_logger

    cfg = _cfg(reward, tmp / f"sb3-{reward}", steps)
    layout, obs_key, action_dim = probe_env(cfg)
    intrinsic = make_intrinsic(cfg, layout, action_dim)
    venv = normalize(make_vec_env(cfg), cfg)
    model = build_model(cfg, venv, intrinsic)
    model.set_logger(sb3_logger(Path(cfg.run_dir), None))

    class Recorder(BaseCallback):  # misc.train.RunCallback's per-step work
        def __init__(self):
            super().__init__(verbose=0)
            self.rec = EpisodeRecorder(cfg.n_envs, obs_key)

        def _on_training_start(self):
            self.rec.reset_tracking(self.model)

        def _on_step(self):
            self.rec.step(self.model, self.locals)
            return True

    env_time = [0.0]

    def timed(fn):
        def call(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                env_time[0] += time.perf_counter() - t
        return call

    for e in venv.unwrapped.envs if hasattr(venv.unwrapped, "envs") else []:
        raw = e.unwrapped
        raw.step, raw.reset = timed(raw.step), timed(raw.reset)
    try:
        t0 = time.perf_counter()
        model.learn(total_timesteps=cfg.total_steps, callback=Recorder(), progress_bar=False)
        wall = time.perf_counter() - t0
        return {"steps": model.num_timesteps, "wall": wall, "rate": model.num_timesteps / wall,
                "env": env_time[0] / wall}
    finally:
        venv.close()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=30_720, help="env steps per loop (~30k)")
    p.add_argument("--env-steps", type=int, default=3_072,
                   help="env steps of each measurement of the env's own rate")
    p.add_argument("--rewards", default="task,misc")
    p.add_argument("--engines", default="lean,sb3")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    rewards = [r for r in args.rewards.split(",") if r]
    engines = [e for e in args.engines.split(",") if e]
    cmd = "OMP_NUM_THREADS=1 python " + " ".join(
        shlex.quote(a) for a in ["benchmarks/ppo_loop_throughput.py", *(argv if argv is not None
                                                                         else sys.argv[1:])])
    load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    results = {}
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        env_after = env_rate(3, args.env_steps)
        for k, reward in enumerate(rewards):
            for engine in engines:
                env_before = env_after
                r = (time_lean if engine == "lean" else time_sb3)(reward, args.steps, tmp)
                env_after = env_rate(3, args.env_steps, seed=k + 1)
                r["env_rate"] = (env_before + env_after) / 2
                results[(engine, reward)] = r
                print(f"{engine:4s} {reward:5s}: {r['rate']:,.0f} steps/s ({r['steps']:,} steps in "
                      f"{r['wall']:.1f} s); env's own rate {env_before:,.0f} before, "
                      f"{env_after:,.0f} after", flush=True)
    load1 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")

    print()
    print(f"Command: `{cmd}`")
    print(f"Machine: {os.cpu_count()} CPUs, load average {load0:.1f} at the start, "
          f"{load1:.1f} at the end; torch {torch.__version__}, 1 torch thread.")
    print("Env's own rate: 3 raw envs, random actions, the mean of the measurements right "
          "before and after the loop.")
    print()
    print("| engine | reward | loop steps/s | env's own rate | loop / env rate | env share of "
          "the loop | other collection | intrinsic + GAE | updates |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for (engine, reward), r in results.items():
        if engine == "lean":
            split = (f"{100 * r['collect_other']:.0f}% | {100 * r['intrinsic']:.0f}% | "
                     f"{100 * r['update']:.0f}%")
        else:
            split = "- | - | -"
        print(f"| {engine} | {reward} | {r['rate']:,.0f} | {r['env_rate']:,.0f} | "
              f"{r['rate'] / r['env_rate']:.2f} | {100 * r['env']:.0f}% | {split} |")
    for reward in rewards:
        if ("lean", reward) in results and ("sb3", reward) in results:
            lean, sb3 = results[("lean", reward)], results[("sb3", reward)]
            print(f"lean / sb3 ({reward}): {lean['rate'] / sb3['rate']:.2f}x in steps/s, "
                  f"{(lean['rate'] / lean['env_rate']) / (sb3['rate'] / sb3['env_rate']):.2f}x "
                  f"relative to the env's own rate, {lean['env'] / sb3['env']:.2f}x in env share")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
