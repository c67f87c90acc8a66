"""Every preset and every paper setting in one place.

- :data:`PRESETS`: named sets of TrainConfig fields (``--preset paper``, ``--preset demo``,
  ``--preset schedule``: the default of ``misc train``);
- :data:`BASE_DEFAULTS`: what a field is when neither the user nor a preset set it;
- the paper's algorithm settings per engine and algorithm: :data:`PAPER_LEAN_DDPG` (the
  defaults of :class:`misc.lean.settings.LeanDDPGSettings`), :data:`PAPER_DDPG`,
  :data:`PAPER_SAC` (SB3 off-policy) and :data:`PAPER_PPO` (SB3 PPO, navigation);
  :func:`paper_algo_kwargs` picks one.

This module imports nothing from the package, so every other module can read it.
"""
from __future__ import annotations

import copy
from typing import Any, Dict, Optional

OFFPOLICY_ALGOS = ("ddpg", "td3", "sac")

#: The MISC estimator's settings (the defaults of misc.rewards.misc_reward.MISCReward and
#: what a fresh MISC run records in config.yaml's ``intrinsic``): the MI reward is
#: clip(alpha * transition MI, 0, 1) with alpha 5000, MINE's statistics network has one
#: hidden layer of 128 ReLU units, Adam 1e-3, the moving-average bias correction is off,
#: its rate 0.01.
PAPER_MISC: Dict[str, Any] = {
    "alpha": 5000.0,
    "clip": [0.0, 1.0],
    "hidden": [128],
    "lr": 1e-3,
    "bias_correction": False,
    "ema_rate": 0.01,
    "activation": "relu",
}

#: The paper's manipulation set-up for the lean engine (the original baselines-HER DDPG
#: without relabelling): Adam 1e-3 for actor and critic, buffer 1e6 transitions (whole
#: episodes), batch 256 (the original averaged 16 workers x 256), polyak 0.95, gamma 0.98,
#: 40 gradient steps per cycle then one target update, 3x256 ReLU nets, action L2 1.0,
#: 30% uniform random actions else deterministic + N(0, 0.2), one estimator step on 256
#: whole episodes per gradient step, the original's Bellman target clip ("auto",
#: misc.estimators.returns), raw observations clipped to +-200, normaliser std floor 0.01.
PAPER_LEAN_DDPG: Dict[str, Any] = {
    "learning_rate": 1e-3,
    "buffer_size": 1_000_000,
    "batch_size": 256,
    "tau": 0.05,
    "gamma": 0.98,
    "gradient_steps": 40,
    "net_arch": [256, 256, 256],
    "action_l2": 1.0,
    "random_eps": 0.3,
    "noise": 0.2,
    "mi_updates_per_step": 1.0,
    "mi_batch_episodes": 256,
    "target_clip": "auto",
    "obs_clip": 200.0,
    "norm_eps": 0.01,
    "learning_starts": 0,
}

# The paper's manipulation set-up (spec/misc.md): 3x256 ReLU nets, Adam 1e-3, polyak 0.95
# (SB3 tau = 1 - 0.95), gamma 0.98, batch 256, buffer 1e6, action L2 1.0, random actions
# with probability 0.3 else deterministic + N(0, 0.2), 2 episodes then 40 gradient steps.
# learning_starts = 2 Fetch episodes: SB3 needs data before the first update (the
# original had no warm-up; SB3's warm-up actions are uniform random, close to the 0.3 mix).
_PAPER_COMMON: Dict[str, Any] = dict(
    learning_rate=1e-3,
    buffer_size=1_000_000,
    learning_starts=100,
    batch_size=256,
    tau=0.05,
    gamma=0.98,
    train_freq=(2, "episode"),
    gradient_steps=40,
    net_arch=[256, 256, 256],
    mi_updates_per_step=1.0,
    mi_batch_episodes=256,
    target_clip="auto",  # the original's Bellman target clip (misc.estimators.returns)
)
PAPER_DDPG: Dict[str, Any] = dict(_PAPER_COMMON, action_l2=1.0, random_eps=0.3, noise=0.2)
PAPER_SAC: Dict[str, Any] = dict(_PAPER_COMMON, ent_coef="auto")

#: The navigation PPO set-up of the paper (spec/playground.md). ``batch_size`` is clamped
#: to ``n_steps * n_envs`` by :func:`make_ppo_model`; ``activation_fn`` is a name.
PAPER_PPO: Dict[str, Any] = {
    "learning_rate": 3e-4,
    "n_steps": 1024,
    "batch_size": 4096,
    "n_epochs": 20,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "ent_coef": 5e-3,
    "max_grad_norm": 0.5,
    "clip_range": 0.2,
    "policy_kwargs": {"net_arch": {"pi": [128, 64], "vf": [128, 64]}, "activation_fn": "tanh"},
}


#: Presets. ``fields`` sets TrainConfig fields (only where the user left them None),
#: ``by_algo[algo]`` adds algorithm-specific fields; ``algo_kwargs`` the string
#: ``"paper"`` stands for the paper's dict of that algorithm (PAPER_DDPG / PAPER_SAC of
#: misc.sb3.offpolicy, PAPER_PPO of misc.sb3.onpolicy), looked up when resolving;
#: ``("paper", {...})`` is that dict updated with the overrides.
PRESETS: Dict[str, Dict[str, Any]] = {
    "paper": {
        "doc": "the paper's set-up: DDPG/SAC manipulation, the original schedule (32 envs = "
               "16 workers x 2, one episode each then 40 gradient steps and one target "
               "update; 50 epochs of 80,000 steps = 4 M steps, evaluated every epoch on 100 "
               "held-out episodes and on 320 fresh ones, the original's count), or PPO "
               "navigation (3 envs, 500 iterations of 1024 steps)",
        "fields": {"n_envs": 32, "eval_every": 80_000, "eval_episodes": 100,
                   "checkpoint_every": 400_000, "total_steps": 4_000_000},
        # the Fetch tables (DDPG/TD3/SAC) also log the original's protocol: 320 fresh
        # episodes per evaluation (misc.run.protocols.PAPER_FRESH_EPISODES)
        "by_algo": {
            "ddpg": {"algo_kwargs": "paper", "eval_fresh_episodes": 320},
            "td3": {"algo_kwargs": "paper", "eval_fresh_episodes": 320},
            "sac": {"algo_kwargs": "paper", "eval_fresh_episodes": 320},
            "ppo": {"algo_kwargs": "paper", "n_envs": 3, "total_steps": 500 * 1024 * 3,
                    "eval_every": 10 * 1024 * 3, "eval_episodes": 10,
                    "checkpoint_every": 50 * 1024 * 3},
        },
    },
    "demo": {
        "doc": "a short MISC run (FetchPush by default) that finishes in a few minutes on "
               "2 cores: the paper's schedule (32 envs, 40 gradient steps and one target "
               "update per 1,600 env steps) for 3 epochs (240k steps), evaluated every 40k",
        "fields": {"n_envs": 32, "total_steps": 240_000, "eval_every": 40_000,
                   "eval_episodes": 20, "checkpoint_every": 80_000},
        "by_algo": {
            algo: {"algo_kwargs": ("paper", {"buffer_size": 300_000})}
            for algo in OFFPOLICY_ALGOS
        } | {"ppo": {"n_envs": 2, "total_steps": 12_000, "eval_every": 4_000,
                     "algo_kwargs": {"net_arch": [64, 64], "n_steps": 500, "batch_size": 250,
                                     "n_epochs": 5}}},
    },
}

#: the budget and output fields of a run (how long, how often it evaluates and saves);
#: the ``schedule`` preset leaves them to :data:`BASE_DEFAULTS`
BUDGET_FIELDS = ("total_steps", "eval_every", "eval_episodes", "eval_fresh_episodes",
                 "checkpoint_every")


def _without_budget(layer: Dict[str, Any]) -> Dict[str, Any]:
    return {k: copy.deepcopy(v) for k, v in layer.items() if k not in BUDGET_FIELDS}


#: ``misc train``'s default when neither --preset nor --config names one: the paper's
#: schedule of the algorithm (its envs and algorithm settings) without its budget
PRESETS["schedule"] = {
    "doc": "the paper's schedule without its budget: DDPG/TD3/SAC with 32 envs and the "
           "paper's algorithm settings, PPO with 3 envs and the paper's PPO settings; "
           "total_steps, eval_every, eval_episodes and checkpoint_every are the base "
           "defaults (the default of 'misc train'; --preset none for none)",
    "fields": _without_budget(PRESETS["paper"]["fields"]),
    "by_algo": {algo: _without_budget(layer)
                for algo, layer in PRESETS["paper"]["by_algo"].items()},
}

#: defaults used when neither the user nor the preset set a field
BASE_DEFAULTS: Dict[str, Any] = {
    "total_steps": 100_000,
    "n_envs": 1,
    "eval_every": 10_000,
    "eval_episodes": 10,
    "eval_fresh_episodes": 0,
    "checkpoint_every": 50_000,
}




#: default objective per env family (first match on the env id wins)
DEFAULT_OBJECTIVES = (
    ("bullet_envs/FetchReach", None),  # Reach has no object: no default MI objective
    # the image env's flat states are only its wheels (no robot or ball position)
    ("bullet_envs/PlayGroundImage", None),
    ("bullet_envs/Fetch", "grip_pos:object_pos"),
    ("bullet_envs/PlayGroundTwoBalls", "robot_pos:ball_pos+blue_ball_pos"),
    ("bullet_envs/PlayGround", "robot_pos:ball_pos"),
)


def default_objective(env_id: str, table=None) -> Optional[str]:
    """The default objective of ``env_id``'s env family (``table``: pairs of an env id
    prefix and an objective spec, default :data:`DEFAULT_OBJECTIVES`), None when it has
    none."""
    for prefix, spec in (DEFAULT_OBJECTIVES if table is None else table):
        if env_id.startswith(prefix):
            return spec
    return None


#: DIAYN-init's settings (``intrinsic:`` of a ``diayn-f`` run, every one recorded):
#: ``skill`` -- the fixed skill, or ``best``: the skill whose episodes score the highest
#: mean task reward (misc.run.skills); ``select_episodes`` -- episodes per skill for that choice
DIAYN_INIT_DEFAULTS: Dict[str, Any] = {"skill": "best", "select_episodes": 10}


def diayn_init_settings(settings: Optional[Dict[str, Any]]) -> Dict[str, Any]:
    """The checked settings of a ``diayn-f`` run (:data:`DIAYN_INIT_DEFAULTS` filled in);
    ValueError naming an unknown key or a bad value."""
    import numbers

    given = dict(settings or {})
    unknown = sorted(set(given) - set(DIAYN_INIT_DEFAULTS))
    if unknown:
        raise ValueError(f"reward 'diayn-f': unknown setting(s) {unknown} in intrinsic; valid: "
                         f"{', '.join(DIAYN_INIT_DEFAULTS)}")
    out = {**DIAYN_INIT_DEFAULTS, **given}
    skill = out["skill"]
    if skill != "best" and (isinstance(skill, bool) or not isinstance(skill, numbers.Integral)
                            or skill < 0):
        raise ValueError(f"reward 'diayn-f': intrinsic.skill must be 'best' or a skill index "
                         f">= 0, got {skill!r}")
    n = out["select_episodes"]
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise ValueError(f"reward 'diayn-f': intrinsic.select_episodes must be a positive "
                         f"integer, got {n!r}")
    out["skill"] = skill if skill == "best" else int(skill)
    out["select_episodes"] = int(n)
    return out


def paper_algo_kwargs(algo: str) -> Dict[str, Any]:
    """A copy of the paper's settings of ``algo`` on stable-baselines3 (the SB3 engine's;
    another engine has its own: ``misc.configuration.engines.get_engine(name).paper_algo_kwargs``)."""
    if algo == "ppo":
        return copy.deepcopy(PAPER_PPO)
    return copy.deepcopy(dict(PAPER_SAC if algo == "sac" else PAPER_DDPG))


__all__ = ["PRESETS", "BASE_DEFAULTS", "BUDGET_FIELDS", "PAPER_MISC", "PAPER_LEAN_DDPG", "PAPER_DDPG", "PAPER_SAC", "PAPER_PPO",
           "paper_algo_kwargs", "DEFAULT_OBJECTIVES", "default_objective", "DIAYN_INIT_DEFAULTS",
           "diayn_init_settings"]
