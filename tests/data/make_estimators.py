"""Writes tests/data/estimators/: one saved estimator per method (MISC, MISC-v, ICM,
empowerment, VIME), built on TinyGoal-v0's layout with small networks, updated twice on
fixed random episodes and saved in the checkpoint format (misc.run.checkpoint.save_intrinsic),
plus rewards.json: each one's rewards on fixed transitions, as saved and after one more
update on fixed episodes. tests/test_saved_estimators.py
loads them with the code of the day and compares: the saved-file formats must keep loading.

Run from the repository root: ``python tests/data/make_estimators.py`` (only to make new
fixtures; the committed ones were written by the code of 2026-12-18, before the shared
parts of these methods moved to misc/rewards/common.py)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "estimators"
#: method -> its tiny settings
METHODS = {
    "misc": {"hidden": [8], "alpha": 1.0, "clip": None},         # unclipped: every value counts
    "misc-v": {"hidden": [8], "embed_dim": 4, "alpha": 1.0, "clip": None},
    "icm": {"feature_dim": 4, "encoder_hidden": [8], "inverse_hidden": [8], "forward_hidden": [8],
            "batch_size": 8},
    "empowerment": {"hidden": [8]},
    "vime": {"hidden": [8], "batch_size": 8},
}
OBJECTIVE = "grip_pos:object_pos"


def layout():
    from bullet_envs.layout import ObsLayout

    return ObsLayout((("grip_pos", 3), ("object_pos", 3)))


def build(name: str):
    """A fresh estimator of ``name`` with its tiny settings (seed 0, CPU)."""
    import misc.rewards.methods as methods
    from misc.rewards.registry import BuildContext, spec

    ctx = BuildContext(layout=layout(), action_dim=3, objective=OBJECTIVE, seed=0,
                       device="cpu", env_id="TinyGoal-v0", goal_dim=3)
    if name == "misc":
        from misc.estimators.objective import Objective
        from misc.rewards.misc_reward import MISCReward

        s = dict(METHODS[name])
        return MISCReward(Objective.parse(OBJECTIVE, layout(), action_dim=3),
                          hidden=tuple(s["hidden"]), alpha=s["alpha"], clip=s["clip"], seed=0,
                          device="cpu")
    methods.load(name)
    return spec(name).make(ctx, dict(METHODS[name]))


def episodes(seed: int = 0):
    rng = np.random.default_rng(seed)
    traj = np.cumsum(rng.normal(scale=0.05, size=(6, 11, 6)), axis=1).astype(np.float32)
    acts = rng.uniform(-1, 1, size=(6, 10, 3)).astype(np.float32)
    return traj, acts


def transitions(seed: int = 1):
    rng = np.random.default_rng(seed)
    obs = rng.normal(scale=0.2, size=(20, 6)).astype(np.float32)
    nxt = (obs + rng.normal(scale=0.05, size=obs.shape)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(20, 3)).astype(np.float32)
    return obs, nxt, act


def rewards(est) -> list:
    obs, nxt, act = transitions()
    return [float(x) for x in np.asarray(est.reward(obs, nxt, act), dtype=np.float64)]


def main() -> None:
    from misc.run import checkpoint as ck

    OUT.mkdir(parents=True, exist_ok=True)
    record = {}
    for name in METHODS:
        est = build(name)
        for i in range(2):
            est.update(*episodes(i))
        ck.save_intrinsic(est, OUT / f"{name}.pt")
        record[name] = {"class": type(est).__name__, "rewards": rewards(est)}
        est.update(*episodes(2))  # optimiser, generator, update count restored too
        record[name]["rewards_after_update"] = rewards(est)
    (OUT / "rewards.json").write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {len(record)} estimators to {OUT}")


if __name__ == "__main__":
    sys.path.insert(0, str(HERE.parents[1]))
    main()
