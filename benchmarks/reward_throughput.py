"""Throughput of the MISC reward and cost of the whole-trajectory DV bound vs the pair
surrogate.

1. ``MISCReward.reward`` (the public call: input checks, numpy -> torch, chunked network
   passes, clip, back to numpy) on batches of N random 25-d Fetch-like transitions with
   the original estimator (``grip_pos:object_pos``, 128 ReLU hidden units).
2. Per state, as the trajectory length T grows (B = states // T trajectories): the
   whole-trajectory bound forward (no grad), forward + backward (what ``update`` costs),
   and the pair surrogate forward on the same number of transitions.
3. Per method at the paper's FetchPush sizes (flat state 25, actions 4): labelling a
   batch of ``--label-n`` transitions (``reward``, 256 as in the paper's DDPG batches) and
   one ``update`` on ``--episodes`` episodes of ``--steps`` steps (256 x 50 for MISC; the
   same batch, every transition, for the others), each method with its default settings
   (``--methods`` picks which).

Prints the results (a markdown table and the command line that produced them) to stdout;
writes them to the tracked ``docs/results/reward_throughput.md`` only with ``--write``
(or to another file with ``--out PATH``).

    OMP_NUM_THREADS=1 python benchmarks/reward_throughput.py --threads 1
    OMP_NUM_THREADS=1 python benchmarks/reward_throughput.py --threads 1 --write
    python benchmarks/reward_throughput.py --sizes 256 --lengths 2 10 --states 1024   # quick
"""
from __future__ import annotations

import argparse
import os
import platform
import shlex
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from bullet_envs.layout import ObsLayout
from misc.estimators.mine import StatisticsNetwork, dv_bound, pair_mi, within_permutations
from misc.estimators.objective import Objective
from misc.rewards import BuildContext, MISCReward, spec

FETCH = ObsLayout((("grip_pos", 3), ("object_pos", 3), ("object_rel_pos", 3),
                   ("gripper_state", 2), ("object_rot", 3), ("object_velp", 3),
                   ("object_velr", 3), ("grip_velp", 3), ("gripper_vel", 2)))
ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs/results/reward_throughput.md"


def timeit(fn, repeats: int):
    """(best, median) seconds of ``repeats`` calls after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def bench_reward(sizes, device="cpu", seed=0):
    est = MISCReward(Objective.parse("grip_pos:object_pos", FETCH), seed=seed, device=device)
    rng = np.random.default_rng(seed)
    rows = []
    for n in sizes:
        obs = rng.normal(size=(n, 25)).astype(np.float32)
        nxt = obs + rng.normal(scale=0.01, size=(n, 25)).astype(np.float32)
        repeats = max(3, min(50, (1 << 22) // n))
        best, med = timeit(lambda: est.reward(obs, nxt), repeats)
        rows.append((n, repeats, best, med, n / best, n / med))
        print(f"reward N={n:>8}: best {best * 1e3:9.3f} ms  median {med * 1e3:9.3f} ms  "
              f"{n / best / 1e6:7.3f} M transitions/s (best)", flush=True)
    rows.append(est.chunk_size)
    return rows


def bench_lengths(lengths, states, seed=0):
    torch.manual_seed(seed)
    net = StatisticsNetwork(3, 3, (128,))
    gen = torch.Generator().manual_seed(seed)
    rows = []
    for T in lengths:
        B = max(1, states // T)
        n = B * T
        c, g = torch.randn(B, T, 3), torch.randn(B, T, 3)
        c0, g0, c1, g1 = (torch.randn(n, 3) for _ in range(4))

        def fwd():
            with torch.no_grad():
                perm = within_permutations(B, T, gen)
                return dv_bound(net, c, g, perm)

        def fwd_bwd():
            net.zero_grad(set_to_none=True)
            perm = within_permutations(B, T, gen)
            (-dv_bound(net, c, g, perm).mean()).backward()

        def pair():
            with torch.no_grad():
                return pair_mi(net, c0, g0, c1, g1)

        r = 10
        t_f, _ = timeit(fwd, r)
        t_fb, _ = timeit(fwd_bwd, r)
        t_p, _ = timeit(pair, r)
        rows.append((T, B, t_f / n, t_fb / n, t_p / n))
        print(f"T={T:>5} B={B:>6}: bound fwd {t_f / n * 1e9:7.1f} ns/state  fwd+bwd "
              f"{t_fb / n * 1e9:7.1f} ns/state  pair fwd {t_p / n * 1e9:7.1f} ns/transition",
              flush=True)
    return rows


#: part 3: label -> (registry name, settings, what the row says)
METHODS = {
    "misc": (None, {}, "MISC, grip_pos:object_pos, 1x128 ReLU"),
    "icm": ("icm", {}, "ICM, whole state, features 288, 256-unit nets"),
    "empowerment": ("empowerment", {"state": "object_pos"},
                    "empowerment I(A; object_pos), state rewards (16 samples), 2x128 nets"),
    "empowerment-transition": ("empowerment", {"state": "object_pos",
                                               "reward_mode": "transition"},
                               "empowerment I(A; object_pos), transition rewards"),
    "vime": ("vime", {}, "VIME, whole state, BNN 1x32, 10 weight draws, minibatch 256"),
    "misc-v": ("misc-v", {}, "MISC(v), grip_pos:object_pos, InfoNCE over 51 states, 2x(1x64)"),
    "diayn": ("diayn", {"n_skills": 5, "state": "object_pos"},
              "DIAYN q(z | object_pos), 5 skills, 2x300 ReLU, minibatch 128"),
    "discern": ("discern", {}, "DISCERN e(object_pos), K 31 decoys, 2x128 ReLU -> 32, all episodes"),
    "misc+discern": ("misc+discern", {}, "MISC (1x128) + DISCERN (K 31, 2x128 -> 32), summed"),
}


def bench_methods(methods, label_n, episodes, steps, seed=0):
    """(label, description, label seconds best, update seconds best, update repeats)."""
    rng = np.random.default_rng(seed)
    tr = np.cumsum(rng.normal(scale=0.01, size=(episodes, steps + 1, 25)), axis=1)
    tr = (tr + rng.normal(size=(1, 1, 25))).astype(np.float32)
    acts = rng.uniform(-1, 1, size=(episodes, steps, 4)).astype(np.float32)
    obs = tr[:, :-1].reshape(-1, 25)[:label_n]
    nxt = tr[:, 1:].reshape(-1, 25)[:label_n]
    a = acts.reshape(-1, 4)[:label_n]
    ctx = BuildContext(layout=FETCH, action_dim=4, objective="grip_pos:object_pos", seed=seed)
    rows = []
    for label in methods:
        name, settings, text = METHODS[label]
        o_, n_, t_ = obs, nxt, tr
        if name is None:
            est = MISCReward(Objective.parse("grip_pos:object_pos", FETCH), seed=seed)
        elif "skill" in spec(name).needs:  # DIAYN: a one-hot skill per episode after the state
            k = int(settings["n_skills"])
            z = np.eye(k, dtype=np.float32)[rng.integers(k, size=episodes)]
            t_ = np.concatenate([tr, np.repeat(z[:, None], steps + 1, axis=1)], axis=-1)
            o_, n_ = (t_[:, :-1].reshape(-1, 25 + k)[:label_n],
                      t_[:, 1:].reshape(-1, 25 + k)[:label_n])
            skill_ctx = BuildContext(layout=ObsLayout(FETCH.fields + (("skill", k),)),
                                     action_dim=4, seed=seed)
            est = spec(name).make(skill_ctx, settings)
        else:
            est = spec(name).make(ctx, settings)
        rkw, ukw = {}, {}
        if getattr(est, "uses_goals", False):  # DISCERN: one goal per episode, decoys drawn
            g = np.repeat(rng.normal(size=(episodes, 1, 3)).astype(np.float32), steps, axis=1)
            rkw = {"goals": g.reshape(-1, 3)[:label_n],
                   "last": np.tile(np.arange(steps) == steps - 1, episodes)[:label_n]}
            ukw = {"goals": g}
            est.update(t_, acts, **ukw)
        lab, _ = timeit(lambda: est.reward(o_, n_, a, **rkw), 20)
        upd_repeats = 3
        upd, _ = timeit(lambda: est.update(t_, acts, **ukw), upd_repeats)
        rows.append((label, text, lab, upd, upd_repeats))
        print(f"{label:>24}: label {len(obs)} transitions {lab * 1e3:9.3f} ms   update "
              f"{episodes}x{steps} {upd * 1e3:9.1f} ms", flush=True)
    return rows


def cpu_name():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    p.add_argument("--sizes", type=int, nargs="+", default=[256, 4096, 65536, 1 << 20])
    p.add_argument("--lengths", type=int, nargs="+", default=[2, 10, 50, 200, 1000])
    p.add_argument("--states", type=int, default=1 << 16, help="states per timing in part 2")
    p.add_argument("--methods", nargs="*", default=list(METHODS), choices=list(METHODS),
                   help="methods of part 3 (none: skip it)")
    p.add_argument("--label-n", type=int, default=256, help="transitions labelled in part 3")
    p.add_argument("--episodes", type=int, default=256, help="episodes per update in part 3")
    p.add_argument("--steps", type=int, default=50, help="steps per episode in part 3")
    dest = p.add_mutually_exclusive_group()
    dest.add_argument("--write", action="store_true",
                      help=f"also write the results to {RESULTS.relative_to(ROOT)} (tracked)")
    dest.add_argument("--out", type=Path, default=None, metavar="PATH",
                      help="also write the results to PATH")
    p.add_argument("--note", default="", help="free text added to the machine notes")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    if min(args.sizes) <= 0 or min(args.lengths) <= 0 or args.states <= 0:
        p.error("--sizes, --lengths and --states must be positive")
    if min(args.label_n, args.episodes, args.steps) <= 0:
        p.error("--label-n, --episodes and --steps must be positive")
    if args.label_n > args.episodes * args.steps:
        p.error("--label-n must be at most --episodes x --steps")
    if args.threads is not None and args.threads <= 0:
        p.error("--threads must be positive")
    out = RESULTS if args.write else args.out
    if args.threads:
        torch.set_num_threads(args.threads)
    threads = torch.get_num_threads()
    print(f"torch {torch.__version__}, {threads} thread(s), {os.cpu_count()} CPUs: {cpu_name()}")
    reward_rows = bench_reward(args.sizes)
    chunk = reward_rows.pop()
    length_rows = bench_lengths(args.lengths, args.states)
    method_rows = bench_methods(args.methods, args.label_n, args.episodes, args.steps)

    script = Path(__file__).resolve()
    script = script.relative_to(ROOT) if script.is_relative_to(ROOT) else script
    cmd = "python " + shlex.join([str(script)] + argv)
    env_threads = os.environ.get("OMP_NUM_THREADS", "unset")
    lines = [
        "# MISC reward throughput",
        "",
        f"Command: `OMP_NUM_THREADS={env_threads} {cmd}`" if env_threads != "unset" else f"Command: `{cmd}`",
        "",
        f"Machine: {cpu_name()}, {os.cpu_count()} CPUs, torch {torch.__version__} on CPU, "
        f"torch threads {threads}, OMP_NUM_THREADS={env_threads}, Python "
        f"{platform.python_version()}. {args.note}".rstrip(),
        "",
        "Run once. Timings are best-of-repeats wall clock (one warm-up call first).",
        "",
        f"## `MISCReward.reward` (grip_pos:object_pos, 1x128 ReLU, chunk size {chunk})",
        "",
        "| transitions N | repeats | best ms | median ms | M transitions/s (best) | M transitions/s (median) |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for n, rep, best, med, tb, tm in reward_rows:
        lines.append(f"| {n} | {rep} | {best * 1e3:.3f} | {med * 1e3:.3f} | {tb / 1e6:.3f} | {tm / 1e6:.3f} |")
    lines += [
        "",
        f"## Whole-trajectory DV bound vs pair surrogate (about {args.states} states per timing)",
        "",
        "Time per state (ns). The bound uses one within-trajectory permutation, so its cost",
        "per state does not grow with T; the pair surrogate evaluates T four times per",
        "transition (two joint, two swapped pairs) where the bound evaluates it twice per state.",
        "",
        "| T | B | bound fwd ns/state | bound fwd+bwd ns/state | pair fwd ns/transition | pair / bound fwd |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for T, B, f, fb, pr in length_rows:
        lines.append(f"| {T} | {B} | {f * 1e9:.1f} | {fb * 1e9:.1f} | {pr * 1e9:.1f} | {pr / f:.2f} |")
    if method_rows:
        lines += [
            "",
            "## Label and update cost per method (FetchPush sizes: state 25, actions 4)",
            "",
            f"Label: `reward` on {args.label_n} transitions (best of 20). Update: one `update` "
            f"on {args.episodes} episodes x {args.steps} steps, every transition "
            f"(best of {method_rows[0][4]}). Default settings of each method.",
            "",
            "| method | settings | label ms | M transitions/s | update ms | update us/transition |",
            "|---|---|---:|---:|---:|---:|",
        ]
        n_upd = args.episodes * args.steps
        for label, text_, lab, upd, _ in method_rows:
            lines.append(f"| {label} | {text_} | {lab * 1e3:.3f} | {args.label_n / lab / 1e6:.3f} | "
                         f"{upd * 1e3:.1f} | {upd / n_upd * 1e6:.2f} |")
    text = "\n".join(lines) + "\n"
    print()
    print(text, end="")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(f"\nwrote {out}")
    else:
        print(f"\n(not written; add --write to update {RESULTS.relative_to(ROOT)})")


if __name__ == "__main__":
    main()
