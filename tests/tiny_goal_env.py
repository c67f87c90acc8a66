"""Tiny, fast stand-ins for the bullet envs, used by the trainer's tests.

``TinyGoal-v0``: a goal-conditioned Dict env like Fetch (observation / achieved_goal /
desired_goal, ``compute_reward``, ``info["is_success"]``, sparse -1/0 reward, 10 steps):
a point "gripper" moves by ``0.1 * action`` and drags an "object" along while it is
within 0.15 of it. ``TinyBox-v0``: the same world with a flat Box observation
(``obs_key=None``, PlayGround-like reward 1 on success). Both expose ``obs_layout``.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import register, registry

from bullet_envs.layout import ObsLayout

LAYOUT = ObsLayout((("grip_pos", 3), ("object_pos", 3)))
STEPS = 10


class _TinyWorld(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    obs_layout = LAYOUT

    def __init__(self, render_mode=None, width=32, height=32):
        self.render_mode = render_mode
        self.width, self.height = width, height
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.grip = np.zeros(3)
        self.obj = np.zeros(3)
        self.goal = np.zeros(3)

    def _state(self):
        return np.concatenate([self.grip, self.obj]).astype(np.float64)

    def _reset_world(self, seed):
        super().reset(seed=seed)
        rng = self.np_random
        self.grip = np.zeros(3)
        self.obj = rng.uniform(-0.3, 0.3, 3)
        self.goal = rng.uniform(-0.5, 0.5, 3)

    def _move(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(3), -1, 1)
        old = self.grip.copy()
        self.grip = np.clip(self.grip + 0.1 * a, -1, 1)
        if np.linalg.norm(old - self.obj) < 0.15:
            self.obj = np.clip(self.obj + (self.grip - old), -1, 1)

    def render(self):
        img = np.zeros((self.height, self.width, 3), dtype=np.uint8)
        for p, c in ((self.grip, 0), (self.obj, 1)):
            x = int((p[0] + 1) / 2 * (self.width - 1))
            y = int((p[1] + 1) / 2 * (self.height - 1))
            img[y, x, c] = 255
        return img


class TinyGoalEnv(_TinyWorld):
    obs_key = "observation"

    def __init__(self, **kw):
        super().__init__(**kw)
        self.observation_space = spaces.Dict({
            "observation": spaces.Box(-np.inf, np.inf, (6,), np.float64),
            "achieved_goal": spaces.Box(-np.inf, np.inf, (3,), np.float64),
            "desired_goal": spaces.Box(-np.inf, np.inf, (3,), np.float64),
        })

    def _obs(self):
        return {"observation": self._state(), "achieved_goal": self.obj.copy(),
                "desired_goal": self.goal.copy()}

    def compute_reward(self, achieved_goal, desired_goal, info):
        d = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        return -(d > 0.2).astype(np.float32)

    def reset(self, seed=None, options=None):
        self._reset_world(seed)
        return self._obs(), {}

    def step(self, action):
        self._move(action)
        obs = self._obs()
        d = np.linalg.norm(self.obj - self.goal)
        info = {"is_success": float(d <= 0.2)}
        return obs, float(self.compute_reward(self.obj, self.goal, info)), False, False, info


class TinyBoxEnv(_TinyWorld):
    obs_key = None

    def __init__(self, **kw):
        super().__init__(**kw)
        self.observation_space = spaces.Box(-np.inf, np.inf, (6,), np.float64)

    def reset(self, seed=None, options=None):
        self._reset_world(seed)
        return self._state(), {}

    def step(self, action):
        self._move(action)
        success = float(np.linalg.norm(self.grip - self.obj) < 0.15)
        return self._state(), success, False, False, {"is_success": success}


for _id, _cls in (("TinyGoal-v0", TinyGoalEnv), ("TinyBox-v0", TinyBoxEnv)):
    if _id not in registry:
        register(id=_id, entry_point=f"{__name__}:{_cls.__name__}", max_episode_steps=STEPS)


class TinyBallEnv(TinyBoxEnv):
    """TinyBox with other state names (no ``object_pos``): an estimator of TinyGoal does
    not fit it."""

    obs_layout = ObsLayout((("robot_pos", 3), ("ball_pos", 3)))


if "TinyBall-v0" not in registry:
    register(id="TinyBall-v0", entry_point=f"{__name__}:TinyBallEnv", max_episode_steps=STEPS)

TINY_OFFPOLICY = {"net_arch": [16, 16], "learning_starts": 40, "batch_size": 32,
                  "gradient_steps": 2, "train_freq": [1, "episode"], "mi_batch_episodes": 8,
                  "buffer_size": 2000}
TINY_PPO = {"net_arch": [16, 16], "n_steps": 20, "batch_size": 40, "n_epochs": 2}
TINY_LEAN = {"net_arch": [16, 16], "batch_size": 32, "gradient_steps": 4, "mi_batch_episodes": 8,
             "buffer_size": 2000}


def tiny_config(run_dir, **kw):
    """A TrainConfig of a run of a few hundred steps on TinyGoal-v0 (DDPG, MISC). The
    engine is SB3's unless ``engine="lean"`` is given (then with TINY_LEAN settings)."""
    from misc.configuration.config import TrainConfig

    algo = kw.get("algo", "ddpg")
    engine = kw.pop("engine", "sb3")
    base = dict(env_id="TinyGoal-v0", algo=algo, reward="misc", engine=engine,
                objective="grip_pos:object_pos", total_steps=200, n_envs=2, eval_every=100,
                eval_episodes=2, checkpoint_every=100, run_dir=str(run_dir),
                intrinsic={"hidden": [16]},
                algo_kwargs=dict(TINY_PPO if algo == "ppo" else
                                 TINY_LEAN if engine == "lean" else TINY_OFFPOLICY))
    if algo == "sac":
        base["algo_kwargs"]["ent_coef"] = 0.1
    base.update(kw)
    return TrainConfig(**base)
