"""Settings of the lean DDPG engine (``TrainConfig.algo_kwargs`` when ``engine: lean``).

Defaults are the paper's manipulation set-up (the original baselines-HER DDPG without
relabelling). Key names follow the SB3 engine where the knob is the same.
"""
from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Union

from misc.core.presets import PAPER_LEAN_DDPG

_P = PAPER_LEAN_DDPG

#: the engine's registry name (misc.configuration.engines; ``engine: lean`` in configs, state.json)
ENGINE_NAME = "lean"


def merge_settings(base: Dict[str, Any], over: Optional[Dict[str, Any]]) -> Dict[str, Any]:
    """Recursive merge of engine settings: ``over`` wins; nested dicts are merged."""
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge_settings(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


@dataclass
class LeanDDPGSettings:
    learning_rate: float = _P["learning_rate"]            # Adam, actor and critic
    buffer_size: int = _P["buffer_size"]                  # transitions (stored as whole episodes)
    batch_size: int = _P["batch_size"]                    # transitions per gradient step (original: 16 x 256 averaged)
    tau: float = _P["tau"]                                # target update rate (polyak = 1 - tau = 0.95)
    gamma: float = _P["gamma"]
    gradient_steps: int = _P["gradient_steps"]            # per cycle (one episode per env), then ONE target update
    net_arch: List[int] = field(default_factory=lambda: list(_P["net_arch"]))
    action_l2: float = _P["action_l2"]                    # actor loss += action_l2 * mean(pi^2)
    random_eps: float = _P["random_eps"]                  # probability of a uniform random action
    noise: float = _P["noise"]                            # std of the Gaussian action noise
    mi_updates_per_step: float = _P["mi_updates_per_step"]  # estimator steps per gradient step (misc)
    mi_batch_episodes: int = _P["mi_batch_episodes"]      # whole episodes per estimator step
    # Bellman target clip: "auto" (misc.estimators.returns; on Fetch envs and intrinsic-only runs, where
    # the reward range is known), None, or [lo, hi]
    target_clip: Union[str, None, List[float]] = _P["target_clip"]
    obs_clip: float = _P["obs_clip"]                      # raw observations clipped to [-obs_clip, obs_clip]
    norm_eps: float = _P["norm_eps"]                      # std floor of the normaliser
    learning_starts: int = _P["learning_starts"]          # env steps before the first gradient step

    @classmethod
    def keys(cls):
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_kwargs(cls, kwargs: Optional[Dict[str, Any]]) -> "LeanDDPGSettings":
        kw = dict(kwargs or {})
        unknown = sorted(set(kw) - set(cls.keys()))
        if unknown:
            raise ValueError(f"algo_kwargs {unknown} are not settings of the lean DDPG engine; "
                             f"valid: {', '.join(cls.keys())} (or use engine: sb3)")
        s = cls(**kw)
        s.check()
        return s

    def check(self) -> None:
        def pos(name, integer=False, zero=False):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if integer:
                ok = ok and float(v).is_integer()
            if not ok or not (v >= 0 if zero else v > 0):
                raise ValueError(f"algo_kwargs {name} must be a {'non-negative' if zero else 'positive'} "
                                 f"{'integer' if integer else 'number'}, got {v!r}")
        for name in ("learning_rate", "obs_clip", "norm_eps"):
            pos(name)
        for name in ("buffer_size", "batch_size", "gradient_steps", "mi_batch_episodes"):
            pos(name, integer=True)
        pos("learning_starts", integer=True, zero=True)
        for name in ("action_l2", "noise", "mi_updates_per_step"):
            pos(name, zero=True)
        for name in ("tau", "random_eps"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= v <= 1.0:
                raise ValueError(f"algo_kwargs {name} must be in [0, 1], got {v!r}")
        if not isinstance(self.gamma, (int, float)) or not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"algo_kwargs gamma must be in [0, 1), got {self.gamma!r}")
        if (not isinstance(self.net_arch, (list, tuple)) or not self.net_arch
                or any(not isinstance(h, int) or isinstance(h, bool) or h <= 0 for h in self.net_arch)):
            raise ValueError(f"algo_kwargs net_arch must be a list of positive widths, got {self.net_arch!r}")
        tc = self.target_clip
        if not (tc is None or tc == "auto" or (isinstance(tc, (list, tuple)) and len(tc) == 2
                                                and float(tc[0]) <= float(tc[1]))):
            raise ValueError(f"algo_kwargs target_clip must be 'auto', null or [lo, hi], got {tc!r}")

    def to_dict(self) -> Dict[str, Any]:
        return dataclasses.asdict(self)


__all__ = ["LeanDDPGSettings", "PAPER_LEAN_DDPG", "ENGINE_NAME", "merge_settings"]
