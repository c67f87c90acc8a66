"""Is a circle as rewarding as a straight line under a wheel-balance MISC estimator?

The wheel-balance objective ``right_wheel:left_wheel`` rewards the MI between the two
wheels' states (sin q, cos q, qdot each). Two wheels turning at equal speeds (a straight
line) and at a fixed ratio (a circle) both make one wheel's state a function of the
other's. This script drives PlayGround-v1 with fixed wheel commands (straight, gentle and
tight circles, turning in place), random actions and, if given, a run's own policy, and
scores each with the run's estimator: the MI reward per step, and how the path looks
(straightness = net displacement / path length, net yaw).

    OMP_NUM_THREADS=1 python experiments/wheel_mi.py runs/analyses/pg-wheel-s0
"""
from __future__ import annotations

import argparse

import numpy as np

import bullet_envs  # noqa: F401
from bullet_envs.playground import PlayGroundEnv

COMMANDS = {"straight [0.8, 0.8]": (0.8, 0.8), "gentle circle [0.6, 0.8]": (0.6, 0.8),
            "tight circle [0.2, 0.8]": (0.2, 0.8), "turn in place [-0.5, 0.5]": (-0.5, 0.5)}


def episode(env, act, seed):
    obs, _ = env.reset(seed=seed)
    S, A = [obs], []
    for _ in range(200):
        a = np.asarray(act(obs), np.float32)
        obs, *_ = env.step(a)
        S.append(obs)
        A.append(a)
    return np.array(S), np.array(A)


def path_stats(S, lay):
    xy = S[:, lay.slice("robot_pos")][:, :2]
    yaw = np.unwrap(S[:, lay.slice("robot_rpy")][:, 2])
    length = np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()
    straight = np.linalg.norm(xy[-1] - xy[0]) / max(length, 1e-9)
    return straight, yaw[-1] - yaw[0], length


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run_dir", help="a wheel-balance MISC run (its latest checkpoint)")
    p.add_argument("--episodes", type=int, default=10)
    args = p.parse_args(argv)
    from misc.run.runs import load_run

    run = load_run(args.run_dir)
    est = run.intrinsic
    env = PlayGroundEnv()
    lay = env.obs_layout
    rng = np.random.default_rng(0)
    policies = {k: (lambda o, c=v: c) for k, v in COMMANDS.items()}
    policies["random"] = lambda o: rng.uniform(-1, 1, 2)
    policy_env = run.make_env()
    print(f"estimator of {args.run_dir} ({run.checkpoint.name}); {args.episodes} episodes each")
    print("| driving | MI reward per step | straightness | net yaw (rad) | path (m) |")
    print("|---|---:|---:|---:|---:|")
    rows = list(policies.items()) + [("the run's policy", None)]
    for name, act in rows:
        r, st, ny, ln = [], [], [], []
        for ep in range(args.episodes):
            if act is None:  # the run's own policy, through its training wrappers
                obs, _ = policy_env.reset(seed=ep)
                S, A = [obs], []
                for _ in range(200):
                    a = run.predict(obs)
                    obs, *_ = policy_env.step(a)
                    S.append(obs)
                    A.append(a)
                S, A = np.array(S, np.float32), np.array(A, np.float32)
            else:
                S, A = episode(env, act, ep)
            r.append(float(np.mean(est.reward(S[:-1], S[1:], A))))
            s_, y_, l_ = path_stats(S, lay)
            st.append(s_)
            ny.append(y_)
            ln.append(l_)
        print(f"| {name} | {np.mean(r):.3f} | {np.mean(st):.2f} | {np.mean(ny):.1f} | "
              f"{np.mean(ln):.1f} |")
    env.close()
    policy_env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
