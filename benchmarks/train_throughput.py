"""Training throughput: env steps per second of the whole training loop at the paper's
schedule (collection in 32 envs, rewards, estimator steps, actor/critic steps, one target
update per cycle of 1,600 env steps and 40 gradient steps) on FetchPush.

    OMP_NUM_THREADS=1 python benchmarks/train_throughput.py                 # print figures
    OMP_NUM_THREADS=1 python benchmarks/train_throughput.py --write         # ... and write
                                                    # docs/results/train_throughput.md

Each configuration builds a fresh run, plays ``--warmup`` cycles (not timed), then times
``--cycles`` cycles and reports env steps/s with the time split into collection (env
steps, policy forward passes, storing), estimator steps, reward computation and
actor/critic steps. ``misc-r`` uses the frozen estimator of a one-cycle MISC run made on the
spot (a frozen estimator costs the same whatever it learned). ``--engines sb3`` also times
the stable-baselines3 engine on the same schedule (n_envs 32, 40 gradient steps per 1,600
env steps, batch 256), from the difference of two training budgets so that set-up time
cancels. Figures depend on what else runs on the machine: run it on a quiet one.

The PPO rows (``--ppo-rewards``, default task, misc, icm and empowerment; ``--ppo-rewards ""``
leaves them out) time PPO on PlayGround-v1 at the paper's settings (3 envs, rollouts of
1,024 steps per env, 20 epochs) with both PPO loops (``--ppo-engines lean,sb3``: the lean
PPO engine and the SB3 engine), each beside the env's own rate: 3 raw envs with random
actions, measured right before and right after the loop. The loops themselves are the ones
of ``benchmarks/ppo_loop_throughput.py``. Empowerment is timed on the goal state only
(I(A; ball_pos)), as in the paper's navigation comparison.
"""
from __future__ import annotations

import argparse
import platform
import shlex
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ENV = "bullet_envs/FetchPush-v1"
OUT = ROOT / "docs" / "results" / "train_throughput.md"


def _cfg(reward: str, run_dir: Path, batch: int, device: str, estimator_from=None, engine="lean",
         steps: int = 10 ** 9):
    from misc.configuration.config import TrainConfig

    kw = dict(env_id=ENV, reward=reward, preset="paper", run_dir=str(run_dir), total_steps=steps,
              eval_every=0, checkpoint_every=0, device=device, engine=engine,
              save_replay_buffer=False)
    if engine == "lean":
        kw["algo_kwargs"] = {"batch_size": batch}
    else:
        kw["algo_kwargs"] = {"batch_size": batch, "buffer_size": 200_000}
    if estimator_from is not None:
        kw["estimator_from"] = str(estimator_from)
    return TrainConfig(**kw).validate()


def make_misc_source(tmp: Path, device: str) -> Path:
    """A one-cycle MISC run whose estimator misc-r loads."""
    from misc.configuration.config import TrainConfig
    from misc.run.train import train

    cfg = TrainConfig(env_id=ENV, reward="misc", preset="paper", run_dir=str(tmp / "src"),
                      total_steps=1600, eval_every=0, checkpoint_every=0, eval_episodes=1,
                      device=device, algo_kwargs={"gradient_steps": 2})
    return train(cfg, progress=False)


def time_lean(reward: str, batch: int, threads: int, device: str, cycles: int, warmup: int,
              src: Path, tmp: Path) -> Dict[str, float]:
    from misc.lean.trainer import LeanRun

    torch.set_num_threads(threads)
    cfg = _cfg(reward, tmp / f"lean-{reward}-{batch}-{threads}-{device}", batch, device,
               estimator_from=src if reward == "misc-r" else None)
    run = LeanRun(cfg, progress=False)
    try:
        for _ in range(warmup):
            run.cycle()
        if device == "cuda":
            torch.cuda.synchronize()
        for k in run.timers:
            run.timers[k] = 0.0
        t0 = time.perf_counter()
        for _ in range(cycles):
            run.cycle()
        if device == "cuda":
            torch.cuda.synchronize()
        wall = time.perf_counter() - t0
        steps = cycles * run.envs.n * run.spec.horizon
        out = {"steps_per_s": steps / wall, "wall": wall}
        for k in ("collect", "estimator", "reward", "update"):
            out[k] = run.timers[k] / wall
        return out
    finally:
        run.close()


def time_sb3(reward: str, batch: int, threads: int, device: str, cycles: int, src: Path,
             tmp: Path) -> Dict[str, float]:
    from misc.run.train import train

    torch.set_num_threads(threads)
    walls = []
    for k, n in enumerate((2, 2 + cycles)):
        cfg = _cfg(reward, tmp / f"sb3-{reward}-{batch}-{threads}-{k}", batch, device,
                   estimator_from=src if reward == "misc-r" else None, engine="sb3",
                   steps=n * 1600)
        t0 = time.perf_counter()
        train(cfg, progress=False)
        walls.append(time.perf_counter() - t0)
    wall = walls[1] - walls[0]
    return {"steps_per_s": cycles * 1600 / wall, "wall": wall}


def ppo_rows(rewards: List[str], engines: List[str], steps: int, env_steps: int,
             tmp: Path) -> List[str]:
    """Markdown rows of the PPO loops on PlayGround-v1, each beside the env's own rate."""
    if not rewards or not engines:
        return []
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "ppo_loop_throughput", Path(__file__).resolve().parent / "ppo_loop_throughput.py")
    loops = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(loops)
    rows: List[str] = []
    env_after = loops.env_rate(3, env_steps)
    for k, reward in enumerate(rewards):
        for engine in engines:
            env_before = env_after
            r = (loops.time_lean if engine == "lean" else loops.time_sb3)(reward, steps, tmp)
            env_after = loops.env_rate(3, env_steps, seed=k + 1)
            env = (env_before + env_after) / 2
            split = ("-" if engine != "lean" else " / ".join(
                f"{100 * r[key]:.0f}" for key in ("env", "collect_other", "intrinsic", "update")))
            line = (f"| {engine} | {reward} | {r['rate']:,.0f} | {env:,.0f} | "
                    f"{r['rate'] / env:.2f} | {1.536e6 / r['rate'] / 60:.0f} | {split} |")
            print(line, flush=True)
            rows.append(line)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rewards", default="task,misc,misc-r")
    p.add_argument("--batches", default="256,4096")
    p.add_argument("--threads", default="1,2")
    p.add_argument("--devices", default="cpu" + (",cuda" if torch.cuda.is_available() else ""))
    p.add_argument("--engines", default="lean", help="lean and/or sb3")
    p.add_argument("--cycles", type=int, default=5, help="timed cycles of 1,600 env steps")
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--fetch-rewards", dest="rewards_fetch", default=None,
                   help="alias of --rewards; '' leaves the FetchPush rows out")
    p.add_argument("--ppo-rewards", default="task,misc,icm,empowerment",
                   help="PPO rows on PlayGround-v1 ('' for none)")
    p.add_argument("--ppo-engines", default="lean,sb3", help="lean and/or sb3 for the PPO rows")
    p.add_argument("--ppo-steps", type=int, default=30_720,
                   help="env steps per PPO loop (whole rollouts of 3,072)")
    p.add_argument("--ppo-env-steps", type=int, default=3_072,
                   help="env steps of each measurement of the env's own rate")
    p.add_argument("--write", action="store_true", help=f"write {OUT.relative_to(ROOT)}")
    p.add_argument("--out", default=None, help="write the results to this file instead")
    p.add_argument("--note", default="", help="a sentence on the machine's state for the results "
                                              "file (e.g. what else was running)")
    args = p.parse_args(argv)
    if args.cycles < 1 or args.warmup < 1:
        p.error("--cycles and --warmup must be >= 1")
    if args.rewards_fetch is not None:
        args.rewards = args.rewards_fetch
    if args.ppo_steps < 1 or args.ppo_env_steps < 3:
        p.error("--ppo-steps must be >= 1 and --ppo-env-steps >= 3")
    rewards = [r for r in args.rewards.split(",") if r]
    ppo_rewards = [r for r in args.ppo_rewards.split(",") if r]
    ppo_engines = [e for e in args.ppo_engines.split(",") if e]
    for e in ppo_engines:
        if e not in ("lean", "sb3"):
            p.error(f"--ppo-engines: unknown engine {e!r} (lean, sb3)")
    batches = [int(b) for b in args.batches.split(",") if b]
    threads = [int(t) for t in args.threads.split(",") if t]
    devices = [d for d in args.devices.split(",") if d]
    engines = [e for e in args.engines.split(",") if e]
    for d in devices:
        if d == "cuda" and not torch.cuda.is_available():
            p.error("--devices cuda but no CUDA device is available")

    rows: List[str] = []
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        src = make_misc_source(tmp, "cpu") if "misc-r" in rewards else None
        for engine in engines:
            for device in devices:
                for batch in batches:
                    for th in threads:
                        if device == "cuda" and th != threads[0]:
                            continue
                        for reward in rewards:
                            if engine == "lean":
                                r = time_lean(reward, batch, th, device, args.cycles, args.warmup, src, tmp)
                                split = " / ".join(f"{100 * r[k]:.0f}" for k in ("collect", "estimator", "reward", "update"))
                            else:
                                r = time_sb3(reward, batch, th, device, args.cycles, src, tmp)
                                split = "-"
                            m_for_4m = 4e6 / r["steps_per_s"] / 60
                            line = (f"| {engine} | {device} | {batch} | {th} | {reward} | "
                                    f"{r['steps_per_s']:,.0f} | {m_for_4m:.0f} | {split} |")
                            print(line, flush=True)
                            rows.append(line)
        ppo = ppo_rows(ppo_rewards, ppo_engines, args.ppo_steps, args.ppo_env_steps, tmp)
    cmd = "OMP_NUM_THREADS=1 python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *(argv or sys.argv[1:])])
    import pybullet  # noqa: F401
    from importlib.metadata import version

    head = [
        "# Training throughput",
        "",
        f"Command: `{cmd}`",
        "",
        f"Machine: {platform.machine()}, {torch.get_num_threads() and __import__('os').cpu_count()} CPUs, "
        f"Python {platform.python_version()}, torch {torch.__version__}, "
        f"stable-baselines3 {version('stable-baselines3')}, pybullet {version('pybullet')}, "
        f"{time.strftime('%Y-%m-%d')}"
        + (f", GPU {torch.cuda.get_device_name(0)}" if "cuda" in devices else "") + ".",
        "",
        *([args.note, ""] if args.note else []),
        f"FetchPush, the paper's schedule: 32 envs x one 50-step episode per cycle, then 40 "
        f"gradient steps and one target update; {args.cycles} timed cycles after "
        f"{args.warmup} warm-up cycles. Time split = share of the wall time in collection / "
        "estimator steps / reward computation / actor-critic steps (%).",
        "",
        "| engine | device | batch | torch threads | reward | env steps/s | minutes per 4 M steps | time split (%) |",
        "|---|---|---:|---:|---|---:|---:|---|",
    ]
    if not rows:
        head = head[:-4]
    if ppo:
        head_ppo = [
            "",
            f"PPO on PlayGround-v1, the paper's settings (3 envs, rollouts of 1,024 steps per env, "
            f"20 epochs), {args.ppo_steps:,} env steps per loop; the env's own rate is 3 raw envs "
            "with random actions, the mean of a measurement right before and one right after the "
            "loop. Time split (lean loop only) = env step / other collection / intrinsic reward "
            "and GAE / updates (% of the loop's wall time).",
            "",
            "| engine | reward | loop steps/s | env's own rate | loop / env rate | minutes per "
            "1.536 M steps | time split (%) |",
            "|---|---|---:|---:|---:|---:|---|",
        ]
        rows = rows + head_ppo + ppo
    text = "\n".join(head + rows) + "\n"
    print()
    print(text)
    out = Path(args.out) if args.out else (OUT if args.write else None)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
