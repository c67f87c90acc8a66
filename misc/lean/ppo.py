"""Lean PPO: stable-baselines3's PPO (``MlpPolicy`` on a flat Box observation, Box actions,
``VecNormalize`` of observations, the MISC intrinsic reward added before GAE) without the
per-step overhead of its wrapper stack. The algorithm is SB3's, numerically:

* :class:`ActorCritic` is SB3's ``ActorCriticPolicy`` with the same modules, names
  (its ``state_dict`` loads into SB3's policy and back), construction order (so the same
  ``torch.manual_seed`` gives the same initial weights), orthogonal init (gain sqrt(2) for
  the MLPs, 0.01 for the action head, 1 for the value head, biases 0), state-independent
  ``log_std`` and Adam with ``eps=1e-5`` (its ``foreach`` form: the same arithmetic as
  SB3's default single-tensor loop, in fewer calls);
* :class:`ObsNormalizer` is ``misc.run.wrappers.FlooredVecNormalize`` with ``norm_obs``
  only: SB3's ``RunningMeanStd`` (float64, count starting at 1e-4) updated with every
  step's observations (and the reset ones), ``clip((obs - mean) / max(std, 0.01), +-5)``
  cast to float32 (VecNormalize's ``epsilon`` only enters its reward normalisation, which
  is off);
* :func:`compute_gae` is ``RolloutBuffer.compute_returns_and_advantage`` (float32, the
  same expression order), and a rollout bootstraps truncations as ``collect_rollouts``
  does: ``reward += gamma * V(normalised terminal observation)``;
* :func:`ppo_update` is ``PPO.train`` (clip_range_vf None): ``n_epochs`` passes over a
  ``np.random.permutation`` of the env-major flattened rollout in minibatches of
  ``batch_size``, advantages normalised per minibatch (length > 1), clipped surrogate,
  MSE value loss, ``-mean(entropy)``, ``pg + ent_coef * ent + vf_coef * value``, grad-norm
  clip, the optional ``target_kl`` stop, and the same statistics;
* :class:`IntrinsicEpisodes` is ``misc.sb3.onpolicy.IntrinsicRolloutBuffer``'s part:
  before GAE the task reward is reweighted (``+= (w_task - 1) * task``), the estimator is
  trained on the episodes completed in this rollout (accumulated across rollouts,
  ``mi_epochs`` passes in batches of ``mi_batch_episodes`` per episode length), then
  ``w_intrinsic * reward(raw_obs, raw_next_obs, clipped actions)`` is added.

What is different is only how it gets there: the raw envs are stepped directly
(:class:`FlatVecEnv`: the unwrapped envs, gymnasium's TimeLimit and SB3's ClipObservation
to +-200 done here), the policy's rollout forward pass is numpy over all envs at once (a
float32 copy of the weights, retaken whenever torch's version counters say a parameter
changed; it agrees with SB3's torch forward to ~1e-7, the last bits of float32 sums), the
sampling noise comes from torch's global generator exactly as ``Normal.rsample`` draws it,
and the update indexes ready-made tensors. The random streams are consumed as SB3
consumes them (torch: initial weights, one normal draw per rollout step; numpy's global
generator: the estimator's episode order, then one permutation per epoch), so a seeded
run follows SB3's run of the same seed to float32 rounding (tests/test_lean_ppo.py
checks two whole iterations on a toy env).
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from misc.run.episodes import pop_completed, train_on_episodes

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU,
               "gelu": nn.GELU}
#: numpy versions of the activations the rollout forward pass evaluates without torch
_NP_ACTIVATIONS = {nn.Tanh: np.tanh, nn.ReLU: lambda x: np.maximum(x, np.float32(0.0))}
_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))
_HALF_LOG_2PI_E = 0.5 + 0.5 * math.log(2 * math.pi)
_F32_LOG_SQRT_2PI = np.float32(_LOG_SQRT_2PI)


class UnsupportedSetting(ValueError):
    """An SB3 PPO setting this engine does not implement."""


# ------------------------------------------------------------------------ settings
def _net_arch(net_arch) -> Dict[str, List[int]]:
    """SB3's ``net_arch``: None (``pi = vf = [64, 64]``), a list (both) or ``{pi, vf}``."""
    if net_arch is None:
        return {"pi": [64, 64], "vf": [64, 64]}
    if isinstance(net_arch, dict):
        bad = sorted(set(net_arch) - {"pi", "vf"})
        if bad:
            raise UnsupportedSetting(f"net_arch keys {bad}: only 'pi' and 'vf'")
        arch = {k: list(net_arch.get(k, [])) for k in ("pi", "vf")}
    elif isinstance(net_arch, (list, tuple)):
        arch = {"pi": list(net_arch), "vf": list(net_arch)}
    else:
        raise UnsupportedSetting(f"net_arch must be a list or {{pi, vf}}, got {net_arch!r}")
    for k, dims in arch.items():
        if any(not isinstance(d, int) or isinstance(d, bool) or d <= 0 for d in dims):
            raise UnsupportedSetting(f"net_arch {k} must list positive widths, got {dims!r}")
    return arch


def _activation(act) -> type:
    if isinstance(act, str):
        try:
            return ACTIVATIONS[act.lower()]
        except KeyError:
            raise UnsupportedSetting(f"unknown activation_fn {act!r}; choose one of "
                                     f"{', '.join(ACTIVATIONS)}") from None
    if isinstance(act, type) and issubclass(act, nn.Module):
        return act
    raise UnsupportedSetting(f"activation_fn must be a name or an nn.Module class, got {act!r}")


@dataclass
class PPOSettings:
    """SB3 PPO's settings (its defaults), plus the intrinsic reward's ``mi_epochs`` and
    ``mi_batch_episodes`` (``misc.sb3.onpolicy.MISCPPO``'s)."""

    learning_rate: float = 3e-4
    n_steps: int = 2048
    batch_size: int = 64
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    normalize_advantage: bool = True
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: Optional[float] = None
    stats_window_size: int = 100
    net_arch: Dict[str, List[int]] = field(default_factory=lambda: _net_arch(None))
    activation_fn: str = "tanh"
    log_std_init: float = 0.0
    ortho_init: bool = True
    mi_epochs: int = 1
    mi_batch_episodes: int = 64

    #: SB3 keys accepted when they have the value SB3 PPO defaults to (nothing to do)
    _NO_OP = {"clip_range_vf": None, "use_sde": False, "sde_sample_freq": -1,
              "policy": "MlpPolicy", "rollout_buffer_class": None,
              "rollout_buffer_kwargs": None}
    #: accepted and ignored: where the trainer takes these from (device: the engine runs
    #: on the CPU; verbose: logging is the trainer's)
    _IGNORED = ("device", "verbose", "tensorboard_log")

    @classmethod
    def from_kwargs(cls, algo_kwargs: Optional[Dict[str, Any]], n_envs: int = 1) -> "PPOSettings":
        """Settings from SB3 PPO keyword arguments (``TrainConfig.algo_kwargs``: e.g.
        ``misc.core.presets.PAPER_PPO``). ``policy_kwargs`` may hold ``net_arch``,
        ``activation_fn`` (a name or class), ``log_std_init`` and ``ortho_init``; ``net_arch``
        is also accepted at the top level (as ``make_ppo_model`` does). ``batch_size`` is
        clamped to ``n_steps * n_envs``. Anything else is an :class:`UnsupportedSetting`."""
        kw = dict(algo_kwargs or {})
        pk = dict(kw.pop("policy_kwargs", None) or {})
        if "net_arch" in kw:
            pk["net_arch"] = kw.pop("net_arch")
        for k, default in cls._NO_OP.items():
            if k in kw:
                v = kw.pop(k)
                if v != default and not (k == "policy" and v is None):
                    raise UnsupportedSetting(f"algo_kwargs {k}={v!r} is not supported by the lean "
                                             f"PPO engine (only {default!r})")
        for k in cls._IGNORED:
            kw.pop(k, None)
        policy_keys = ("net_arch", "activation_fn", "log_std_init", "ortho_init")
        bad = sorted(set(pk) - set(policy_keys))
        if bad:
            raise UnsupportedSetting(f"policy_kwargs {bad} are not supported by the lean PPO "
                                     f"engine (only {', '.join(policy_keys)})")
        names = {f.name for f in dataclasses.fields(cls)} - set(policy_keys)
        unknown = sorted(set(kw) - names)
        if unknown:
            raise UnsupportedSetting(f"algo_kwargs {unknown} are not settings of the lean PPO "
                                     f"engine; valid: {', '.join(sorted(names))}, policy_kwargs "
                                     f"({', '.join(policy_keys)})")
        for k in ("learning_rate", "clip_range"):
            if k in kw and (isinstance(kw[k], (str, bool)) or callable(kw[k])):
                raise UnsupportedSetting(f"algo_kwargs {k} must be a constant number "
                                         f"(schedules are not supported), got {kw[k]!r}")
        s = cls(**kw)
        s.net_arch = _net_arch(pk.get("net_arch"))
        act = pk.get("activation_fn", "tanh")
        names_of = {c: n for n, c in ACTIVATIONS.items()}
        if _activation(act) not in names_of:
            raise UnsupportedSetting(f"activation_fn {act!r}: use one of {', '.join(ACTIVATIONS)}")
        s.activation_fn = names_of[_activation(act)]
        s.log_std_init = float(pk.get("log_std_init", 0.0))
        s.ortho_init = bool(pk.get("ortho_init", True))
        s.check()
        rollout = int(s.n_steps) * int(n_envs)
        if rollout <= 1 and s.normalize_advantage:
            raise ValueError("n_steps * n_envs must be > 1 when normalize_advantage (as SB3's PPO)")
        if s.batch_size > rollout:  # as misc.sb3.onpolicy.make_ppo_model
            s.batch_size = rollout
        return s

    def check(self) -> None:
        def num(name, integer=False, lo=0.0, lo_open=True, hi=None):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if ok and integer:
                ok = float(v).is_integer()
            if ok:
                ok = (v > lo if lo_open else v >= lo) and (hi is None or v <= hi)
            if not ok:
                raise ValueError(f"algo_kwargs {name} must be a {'positive' if lo_open else 'non-negative'}"
                                 f" {'integer' if integer else 'number'}"
                                 f"{'' if hi is None else f' <= {hi}'}, got {v!r}")
            setattr(self, name, int(v) if integer else float(v))
        for name in ("n_steps", "batch_size", "n_epochs", "stats_window_size", "mi_batch_episodes"):
            num(name, integer=True)
        num("mi_epochs", integer=True, lo_open=False)
        num("learning_rate")
        num("clip_range")
        num("max_grad_norm")
        for name in ("ent_coef", "vf_coef"):
            num(name, lo_open=False)
        num("gamma", lo_open=False, hi=1.0)
        num("gae_lambda", lo_open=False, hi=1.0)
        if self.target_kl is not None:
            num("target_kl")
        if not isinstance(self.normalize_advantage, bool):
            raise ValueError(f"algo_kwargs normalize_advantage must be true or false, "
                             f"got {self.normalize_advantage!r}")

    def to_dict(self) -> Dict[str, Any]:
        return dataclasses.asdict(self)


# ------------------------------------------------------------------------ the policy
def _mlp(in_dim: int, dims: Sequence[int], act: type) -> nn.Sequential:
    layers: List[nn.Module] = []
    for d in dims:
        layers += [nn.Linear(in_dim, d), act()]
        in_dim = d
    return nn.Sequential(*layers)


def _ortho_init(module: nn.Module, gain: float) -> None:
    if isinstance(module, nn.Linear):  # SB3's BasePolicy.init_weights
        nn.init.orthogonal_(module.weight, gain=gain)
        if module.bias is not None:
            module.bias.data.fill_(0.0)


class ActorCritic(nn.Module):
    """SB3's ``ActorCriticPolicy`` for a flat Box observation and a Box action: separate
    pi and vf MLPs on the (normalised) observation, a linear action-mean head
    ``action_net``, a state-independent ``log_std``, a linear ``value_net``; parameter names
    and order as SB3's (``log_std``, ``mlp_extractor.policy_net.*``,
    ``mlp_extractor.value_net.*``, ``action_net.*``, ``value_net.*``)."""

    def __init__(self, obs_dim: int, act_dim: int, net_arch=None, activation_fn="tanh",
                 log_std_init: float = 0.0, ortho_init: bool = True,
                 learning_rate: float = 3e-4):
        super().__init__()
        arch = _net_arch(net_arch)
        self.act_cls = _activation(activation_fn)
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        # created in SB3's order: pi layers, vf layers, action head, log_std, value head
        self.mlp_extractor = nn.Module()
        self.mlp_extractor.policy_net = _mlp(self.obs_dim, arch["pi"], self.act_cls)
        self.mlp_extractor.value_net = _mlp(self.obs_dim, arch["vf"], self.act_cls)
        latent_pi = arch["pi"][-1] if arch["pi"] else self.obs_dim
        latent_vf = arch["vf"][-1] if arch["vf"] else self.obs_dim
        self.action_net = nn.Linear(latent_pi, self.act_dim)
        self.log_std = nn.Parameter(torch.ones(self.act_dim) * log_std_init, requires_grad=True)
        self.value_net = nn.Linear(latent_vf, 1)
        if ortho_init:
            for module, gain in ((self.mlp_extractor, np.sqrt(2)), (self.action_net, 0.01),
                                 (self.value_net, 1)):
                module.apply(partial(_ortho_init, gain=gain))
        # foreach: the same arithmetic as SB3's default (single-tensor) Adam, fewer calls
        self.optimizer = torch.optim.Adam(self.parameters(), lr=learning_rate, eps=1e-5,
                                          foreach=True)
        self._param_list = list(self.parameters())
        self._np: Optional[tuple] = None
        self._np_versions: tuple = ()
        self._eps: Optional[Tuple[torch.Tensor, np.ndarray]] = None

    # -- torch (training) ---------------------------------------------------------
    def evaluate_actions(self, obs: torch.Tensor, actions: torch.Tensor):
        """``(values (B, 1), log_prob (B,), entropy (B,))``: SB3's ``evaluate_actions``
        with its DiagGaussianDistribution written out (same operations, same order)."""
        latent_pi = self.mlp_extractor.policy_net(obs)
        latent_vf = self.mlp_extractor.value_net(obs)
        mean = self.action_net(latent_pi)
        std = torch.ones_like(mean) * self.log_std.exp()
        log_prob = (-((actions - mean) ** 2) / (2 * std ** 2) - std.log() - _LOG_SQRT_2PI).sum(dim=1)
        values = self.value_net(latent_vf)
        entropy = (_HALF_LOG_2PI_E + torch.log(std)).sum(dim=1)
        return values, log_prob, entropy

    @torch.no_grad()
    def predict_values_t(self, obs: torch.Tensor) -> torch.Tensor:
        return self.value_net(self.mlp_extractor.value_net(obs))

    # -- numpy (rollouts, evaluation) ---------------------------------------------
    def refresh(self) -> None:
        """Take the numpy form (copies) of the current parameters for the rollout forward
        pass; :meth:`forward_np` calls it whenever a parameter changed. The two first
        layers are evaluated as one matrix product (the same numbers up to the last bit of
        a float32 sum)."""
        self._np = None
        self._np_versions = self._versions()
        if self.act_cls not in _NP_ACTIVATIONS or self.log_std.device.type != "cpu":
            return
        with torch.no_grad():
            std = torch.ones(1, self.act_dim) * self.log_std.exp()   # as SB3's distribution
            gauss = ((2 * std ** 2).numpy(), std.log().numpy(), std.numpy())

            def lin(m):
                return m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy()

            pi = [lin(m) for m in self.mlp_extractor.policy_net if isinstance(m, nn.Linear)]
            vf = [lin(m) for m in self.mlp_extractor.value_net if isinstance(m, nn.Linear)]
            heads = (lin(self.action_net), lin(self.value_net))
        act = _NP_ACTIVATIONS[self.act_cls]
        first = None  # both first layers in one matrix (one matmul for the pair)
        if pi and vf:
            first = (np.concatenate([pi[0][0], vf[0][0]], axis=1),
                     np.concatenate([pi[0][1], vf[0][1]]), pi[0][0].shape[1])
        self._np = (pi, vf, heads, first, act, gauss)

    def _versions(self) -> tuple:
        return tuple(p._version for p in self._param_list)

    def forward_np(self, obs: np.ndarray, value: bool = True, mean: bool = True):
        """Action means (N, A) and values (N,) of normalised float32 observations (N, D).
        The numpy form is rebuilt when a parameter changed since (torch's version
        counters: optimiser steps, ``load_state_dict``, in-place edits)."""
        if self._np is None or self._np_versions != self._versions():
            self.refresh()
        if self._np is None:  # no numpy form (activation, device): torch
            with torch.no_grad():
                o = torch.as_tensor(obs, device=self.log_std.device)
                m = self.action_net(self.mlp_extractor.policy_net(o)).cpu().numpy() if mean else None
                v = self.predict_values_t(o).cpu().numpy()[:, 0] if value else None
            return m, v
        pi, vf, ((wa, ba), (wv, bv)), first, act, _ = self._np
        hp = hv = obs
        if first is not None and mean and value:
            w, b, k = first
            h = act(obs @ w + b)
            hp, hv = h[:, :k], h[:, k:]
            pi, vf = pi[1:], vf[1:]
        m = v = None
        if mean:
            for w, b in pi:
                hp = act(hp @ w + b)
            m = hp @ wa + ba
        if value:
            for w, b in vf:
                hv = act(hv @ w + b)
            v = (hv @ wv + bv)[:, 0]
        return m, v

    def _gauss(self):
        """``(2 var, log std, std)`` (1, A) as SB3's DiagGaussianDistribution computes them."""
        if self._np is not None and self._np_versions == self._versions():
            return self._np[5]
        with torch.no_grad():
            std = torch.ones(1, self.act_dim) * self.log_std.detach().cpu().exp()
            return (2 * std ** 2).numpy(), std.log().numpy(), std.numpy()

    def sample_np(self, mean: np.ndarray) -> np.ndarray:
        """Actions drawn around ``mean`` (N, A): ``mean + eps * std`` with ``eps`` drawn as
        ``Normal.rsample`` draws it (``torch.empty(N, A).normal_()``)."""
        std = self._gauss()[2]
        if self._eps is None or tuple(self._eps[0].shape) != mean.shape:
            t = torch.empty(mean.shape)
            self._eps = (t, t.numpy())
        self._eps[0].normal_()  # the same draws as torch.empty(mean.shape).normal_()
        return mean + self._eps[1] * std

    def log_prob_np(self, actions: np.ndarray, mean: np.ndarray) -> np.ndarray:
        """SB3's log-probability of ``actions`` (..., A) under means ``mean`` (elementwise:
        any leading shape, the same numbers)."""
        two_var, log_scale, _ = self._gauss()
        d = actions - mean
        return np.add.reduce(-(d * d) / two_var - log_scale - _F32_LOG_SQRT_2PI, axis=-1)

    def act_np(self, obs: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sampled actions (unclipped), values and log-probabilities for normalised obs
        (N, D): SB3's ``policy(obs)``."""
        mean, value = self.forward_np(obs)
        actions = self.sample_np(mean)
        return actions, value, self.log_prob_np(actions, mean)


# ---------------------------------------------------------------------- normaliser
def _mean_var0(x: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """``np.mean(x, axis=0), np.var(x, axis=0)`` bit for bit: numpy's own steps
    (``numpy._core._methods``), without its wrappers and with the mean computed once."""
    n = np.intp(x.shape[0])
    mean = np.add.reduce(x, axis=0)
    np.true_divide(mean, n, out=mean, casting="unsafe")
    d = np.subtract(x, mean)
    np.square(d, out=d)
    var = np.add.reduce(d, axis=0)
    return mean, np.true_divide(var, n, out=var, casting="unsafe")


class ObsNormalizer:
    """``FlooredVecNormalize(norm_obs=True, norm_reward=False)``'s observation statistics
    (SB3's RunningMeanStd, float64) and normalisation ``clip((obs - mean) / max(sqrt(var),
    std_floor), +-clip_obs)`` as float32."""

    def __init__(self, dim: int, clip_obs: float = 5.0, std_floor: float = 0.01):
        self.clip_obs, self.std_floor = float(clip_obs), float(std_floor)
        self.mean = np.zeros(dim, np.float64)
        self.var = np.ones(dim, np.float64)
        self.count = 1e-4  # RunningMeanStd's epsilon
        self._std = np.maximum(np.sqrt(self.var), self.std_floor)

    def update(self, x: np.ndarray) -> None:
        """RunningMeanStd.update with a batch (n, D) (float32, as VecNormalize gets it)."""
        (batch_mean, batch_var), n = _mean_var0(x), x.shape[0]
        delta = batch_mean - self.mean
        tot = self.count + n
        new_mean = self.mean + delta * n / tot
        m2 = self.var * self.count + batch_var * n + np.square(delta) * self.count * n / (self.count + n)
        self.var = m2 / (self.count + n)
        self.mean = new_mean
        self.count = n + self.count
        self._std = np.maximum(np.sqrt(self.var), self.std_floor)

    def normalize(self, x: np.ndarray) -> np.ndarray:
        y = np.subtract(x, self.mean)
        np.divide(y, self._std, out=y)
        np.minimum(np.maximum(y, -self.clip_obs, out=y), self.clip_obs, out=y)  # np.clip
        return y.astype(np.float32)

    def state_dict(self) -> Dict[str, Any]:
        return {"mean": torch.from_numpy(self.mean.copy()), "var": torch.from_numpy(self.var.copy()),
                "count": float(self.count), "clip_obs": self.clip_obs, "std_floor": self.std_floor}

    def load_state_dict(self, state: Dict[str, Any]) -> None:
        mean = np.asarray(state["mean"], np.float64)
        var = np.asarray(state["var"], np.float64)
        if mean.shape != self.mean.shape or var.shape != self.var.shape:
            raise ValueError(f"normaliser of size {mean.shape} does not fit {self.mean.shape}")
        self.mean, self.var, self.count = mean.copy(), var.copy(), float(state["count"])
        self._std = np.maximum(np.sqrt(self.var), self.std_floor)


# ------------------------------------------------------------------------ the envs
class FlatVecEnv:
    """``n`` raw envs stepped in turn: what ``DummyVecEnv`` of ``gym.make`` -> Monitor ->
    ClipObservation(+-obs_clip) does, on the unwrapped envs. The time limit is gymnasium's
    TimeLimit (``truncated=True`` at ``horizon`` steps); a finished episode's env is reset
    at once (without a seed, as DummyVecEnv does) and its last observation kept.

    ``envs``: the env objects to step (unwrapped, or a reward method's wrapper of one);
    ``closers``: what ``close`` closes (the ``gym.make`` objects)."""

    def __init__(self, envs: Sequence[Any], horizon: Optional[int], obs_clip: Optional[float] = 200.0,
                 closers: Optional[Sequence[Any]] = None):
        self.envs = list(envs)
        self.n = len(self.envs)
        self.horizon = int(horizon) if horizon else None
        self.obs_clip = obs_clip
        self._closers = list(closers) if closers is not None else self.envs
        self.t = np.zeros(self.n, np.int64)
        self.ep_return = [0.0] * self.n
        self.env_time = 0.0  # seconds spent in the envs' step and reset

    def _clip(self, o: np.ndarray) -> np.ndarray:
        if self.obs_clip is not None:  # np.clip's result, without its wrappers
            np.minimum(np.maximum(o, -self.obs_clip, out=o), self.obs_clip, out=o)
        return o

    def reset(self, seeds: Optional[Sequence[Optional[int]]] = None) -> np.ndarray:
        seeds = list(seeds) if seeds is not None else [None] * self.n
        t0 = time.perf_counter()
        obs = [e.reset(seed=s)[0] for e, s in zip(self.envs, seeds)]
        self.env_time += time.perf_counter() - t0
        self.t[:] = 0
        self.ep_return = [0.0] * self.n
        return self._clip(np.array(obs, dtype=np.float32))

    def step(self, actions: np.ndarray):
        """``(obs, rewards, dones, timeouts, finished)``: ``obs`` what the envs show now
        (the reset state where an episode ended), float32 rewards, ``dones = terminated |
        truncated``, ``timeouts = truncated & ~terminated`` (SB3's ``TimeLimit.truncated``),
        ``finished``: ``(env, terminal obs, return, length, info)`` of the episodes that
        ended (the terminal observation clipped like ``obs``)."""
        n = self.n
        obs = [None] * n
        rew = np.empty(n, np.float32)
        dones = np.zeros(n, bool)
        timeouts = np.zeros(n, bool)
        finished = []
        t0 = time.perf_counter()
        for i, env in enumerate(self.envs):
            ob, r, terminated, truncated, info = env.step(actions[i])
            self.t[i] += 1
            if self.horizon is not None and self.t[i] >= self.horizon:
                truncated = True
            rew[i] = r
            self.ep_return[i] += float(r)
            if terminated or truncated:
                dones[i] = True
                timeouts[i] = truncated and not terminated
                term = self._clip(np.array(ob, dtype=np.float32))
                finished.append((i, term, self.ep_return[i], int(self.t[i]), info))
                ob, _ = env.reset()
                self.t[i] = 0
                self.ep_return[i] = 0.0
            obs[i] = ob
        self.env_time += time.perf_counter() - t0
        return self._clip(np.array(obs, dtype=np.float32)), rew, dones, timeouts, finished

    def close(self) -> None:
        for e in self._closers:
            e.close()


# --------------------------------------------------------------------- the rollout
class Rollout:
    """One rollout, ``(n_steps, n_envs, ...)`` arrays as SB3's RolloutBuffer holds them,
    plus the raw data of the intrinsic reward (``raw_obs``, ``raw_next_obs``,
    ``env_actions`` (clipped), ``task_rewards`` (before the timeout bootstrap), ``dones``)."""

    def __init__(self, n_steps: int, n_envs: int, obs_dim: int, act_dim: int):
        T, N = int(n_steps), int(n_envs)
        self.n_steps, self.n_envs, self.obs_dim, self.act_dim = T, N, obs_dim, act_dim
        f = np.float32
        self.observations = np.zeros((T, N, obs_dim), f)
        self.actions = np.zeros((T, N, act_dim), f)
        self.rewards = np.zeros((T, N), f)
        self.episode_starts = np.zeros((T, N), f)
        self.values = np.zeros((T, N), f)
        self.log_probs = np.zeros((T, N), f)
        self.means = np.zeros((T, N, act_dim), f)  # the action means (for the log-probs)
        self.advantages = np.zeros((T, N), f)
        self.returns = np.zeros((T, N), f)
        self.raw_states = np.zeros((T + 1, N, obs_dim), f)  # the states the envs showed
        self.raw_obs = self.raw_states[:-1]                   # (a view)
        self.raw_next_obs = np.zeros((T, N, obs_dim), f)
        self.env_actions = np.zeros((T, N, act_dim), f)
        self.task_rewards = np.zeros((T, N), f)
        self.dones = np.zeros((T, N), bool)
        self.intrinsic_rewards = np.zeros((T, N), f)

    def flat(self, name: str) -> np.ndarray:
        """SB3's ``swap_and_flatten``: env-major ``(n_envs * n_steps, ...)``."""
        a = getattr(self, name)
        return a.swapaxes(0, 1).reshape(self.n_envs * self.n_steps, *a.shape[2:])


def compute_gae(rewards: np.ndarray, values: np.ndarray, episode_starts: np.ndarray,
                last_values: np.ndarray, dones: np.ndarray, gamma: float,
                gae_lambda: float) -> Tuple[np.ndarray, np.ndarray]:
    """SB3's ``RolloutBuffer.compute_returns_and_advantage``: ``(advantages, returns)``
    (float32, (T, N)) from rewards, values, episode starts (T, N), the values of the
    observations after the last step and whether the last step ended an episode (N,)."""
    T = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float32)
    last = 0
    for t in reversed(range(T)):
        if t == T - 1:
            non_terminal = 1.0 - np.asarray(dones).astype(np.float32)
            next_values = np.asarray(last_values, np.float32).reshape(-1)
        else:
            non_terminal = 1.0 - episode_starts[t + 1]
            next_values = values[t + 1]
        delta = rewards[t] + gamma * next_values * non_terminal - values[t]
        last = delta + gamma * gae_lambda * non_terminal * last
        adv[t] = last
    return adv, adv + values


def explained_variance(y_pred: np.ndarray, y_true: np.ndarray) -> float:
    var_y = np.var(y_true)
    return np.nan if var_y == 0 else float(1 - np.var(y_true - y_pred) / var_y)


# ----------------------------------------------------------------- intrinsic reward
class IntrinsicEpisodes:
    """The intrinsic-reward part of ``misc.sb3.onpolicy.IntrinsicRolloutBuffer``:
    per-env episodes in progress (kept across rollouts), the estimator's training on the
    episodes a rollout completes, the reward added before GAE."""

    def __init__(self, n_envs: int, intrinsic=None, w_task: float = 1.0, w_intrinsic: float = 1.0,
                 mi_epochs: int = 1, mi_batch_episodes: int = 64):
        self.n_envs = int(n_envs)
        self.intrinsic = intrinsic
        self.w_task, self.w_intrinsic = float(w_task), float(w_intrinsic)
        self.mi_epochs, self.mi_batch_episodes = int(mi_epochs), int(mi_batch_episodes)
        if self.mi_epochs < 0 or self.mi_batch_episodes < 1:
            raise ValueError("mi_epochs must be >= 0 and mi_batch_episodes >= 1")
        self.reset_episodes()
        self.last_intrinsic_stats: Dict[str, float] = {}
        self.last_mi_stats: Dict[str, float] = {}
        self.recent_episodes: Optional[Tuple[np.ndarray, np.ndarray]] = None

    def reset_episodes(self) -> None:
        self._states: List[List[np.ndarray]] = [[] for _ in range(self.n_envs)]
        self._acts: List[List[np.ndarray]] = [[] for _ in range(self.n_envs)]

    def completed_episodes(self, ro: Rollout) -> Dict[int, List[Tuple[np.ndarray, np.ndarray]]]:
        """Append the rollout to the episodes in progress; pop the finished ones grouped by
        length T (:func:`misc.run.episodes.pop_completed`)."""
        return pop_completed(self._states, self._acts, ro.raw_obs, ro.env_actions, ro.dones,
                             ro.raw_next_obs)

    def train_estimator(self, groups) -> Dict[str, float]:
        return train_on_episodes(self.intrinsic, groups, self.mi_epochs, self.mi_batch_episodes)

    def apply(self, ro: Rollout) -> None:
        """Before GAE: reweight the task reward, train the estimator, add the reward."""
        if self.w_task != 1.0:
            ro.rewards += (self.w_task - 1.0) * ro.task_rewards
        groups = self.completed_episodes(ro)
        if groups:
            T = max(groups, key=lambda k: len(groups[k]))
            eps = groups[T]
            self.recent_episodes = (np.stack([e[0] for e in eps]), np.stack([e[1] for e in eps]))
        self.last_mi_stats = self.train_estimator(groups)
        if self.intrinsic is not None and self.w_intrinsic != 0.0:
            D, A = ro.obs_dim, ro.act_dim
            r = self.intrinsic.reward(ro.raw_obs.reshape(-1, D), ro.raw_next_obs.reshape(-1, D),
                                      ro.env_actions.reshape(-1, A))
            r = np.asarray(r, dtype=np.float32).reshape(ro.n_steps, ro.n_envs)
            ro.intrinsic_rewards[:] = r
            ro.rewards += self.w_intrinsic * r
            self.last_intrinsic_stats = {"mean": float(r.mean()), "std": float(r.std()),
                                         "max": float(r.max())}


# ----------------------------------------------------------------------- the update
def ppo_update(ac: ActorCritic, ro: Rollout, s: PPOSettings,
               permutation: Callable[[int], np.ndarray] = np.random.permutation) -> Dict[str, float]:
    """SB3's ``PPO.train`` on rollout ``ro`` (advantages and returns computed). Returns the
    statistics SB3 logs (``train/...`` without the prefix); ``permutation(N)`` draws each
    epoch's order (numpy's global generator, as SB3's ``RolloutBuffer.get``)."""
    N = ro.n_steps * ro.n_envs
    obs = torch.from_numpy(np.ascontiguousarray(ro.flat("observations")))
    actions = torch.from_numpy(np.ascontiguousarray(ro.flat("actions")))
    old_values = ro.flat("values")
    old_log_prob = torch.from_numpy(np.ascontiguousarray(ro.flat("log_probs")))
    advantages = torch.from_numpy(np.ascontiguousarray(ro.flat("advantages")))
    returns_np = ro.flat("returns")
    returns = torch.from_numpy(np.ascontiguousarray(returns_np))
    clip_range = s.clip_range
    params = list(ac.parameters())
    opt = ac.optimizer
    for g in opt.param_groups:  # SB3's _update_learning_rate (a constant schedule)
        g["lr"] = s.learning_rate
    pg_losses, value_losses, entropy_losses, clip_fractions = [], [], [], []
    approx_kl_divs: List[float] = []
    loss = None
    n_updates = 0
    continue_training = True
    for _epoch in range(s.n_epochs):
        approx_kl_divs = []
        order = torch.from_numpy(permutation(N))
        for start in range(0, N, s.batch_size):
            idx = order[start:start + s.batch_size]
            b_adv, b_old_lp = advantages[idx], old_log_prob[idx]
            values, log_prob, entropy = ac.evaluate_actions(obs[idx], actions[idx])
            values = values.flatten()
            if s.normalize_advantage and len(b_adv) > 1:
                b_adv = (b_adv - b_adv.mean()) / (b_adv.std() + 1e-8)
            ratio = torch.exp(log_prob - b_old_lp)
            policy_loss = -torch.min(b_adv * ratio,
                                     b_adv * torch.clamp(ratio, 1 - clip_range, 1 + clip_range)).mean()
            pg_losses.append(policy_loss.item())
            clip_fractions.append(torch.mean((torch.abs(ratio - 1) > clip_range).float()).item())
            value_loss = F.mse_loss(returns[idx], values)
            value_losses.append(value_loss.item())
            entropy_loss = -torch.mean(entropy)
            entropy_losses.append(entropy_loss.item())
            loss = policy_loss + s.ent_coef * entropy_loss + s.vf_coef * value_loss
            with torch.no_grad():
                log_ratio = log_prob - b_old_lp
                approx_kl = torch.mean((torch.exp(log_ratio) - 1) - log_ratio).cpu().numpy()
                approx_kl_divs.append(approx_kl)
            if s.target_kl is not None and approx_kl > 1.5 * s.target_kl:
                continue_training = False
                break
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, s.max_grad_norm)
            opt.step()
        n_updates += 1
        if not continue_training:
            break
    return {"entropy_loss": float(np.mean(entropy_losses)),
            "policy_gradient_loss": float(np.mean(pg_losses)),
            "value_loss": float(np.mean(value_losses)),
            "approx_kl": float(np.mean(approx_kl_divs)),
            "clip_fraction": float(np.mean(clip_fractions)),
            "loss": float(loss.item()) if loss is not None else float("nan"),
            "explained_variance": explained_variance(old_values, returns_np),
            "std": float(torch.exp(ac.log_std).mean().item()),
            "n_updates": n_updates,
            "clip_range": clip_range}


# ---------------------------------------------------------------------- the engine
class LeanPPO:
    """PPO on a :class:`FlatVecEnv`: :meth:`reset`, then :meth:`collect_rollout` and
    :meth:`train` in turn (SB3's ``learn`` loop). ``intrinsic`` (an
    ``IntrinsicReward`` or None), ``w_task``, ``w_intrinsic``: the reward before GAE.
    ``norm_obs``: the FlooredVecNormalize observation normaliser (``clip_obs``,
    ``std_floor``); off, the policy sees the raw (clipped) observations."""

    def __init__(self, envs: FlatVecEnv, obs_dim: int, act_dim: int, settings: PPOSettings,
                 intrinsic=None, w_task: float = 1.0, w_intrinsic: float = 1.0,
                 norm_obs: bool = True, clip_obs: float = 5.0, std_floor: float = 0.01,
                 action_low=-1.0, action_high=1.0):
        self.envs, self.s = envs, settings
        s = settings
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.ac = ActorCritic(obs_dim, act_dim, s.net_arch, s.activation_fn, s.log_std_init,
                              s.ortho_init, s.learning_rate)
        self.norm = ObsNormalizer(obs_dim, clip_obs, std_floor) if norm_obs else None
        self.action_low = np.asarray(action_low, np.float32)
        self.action_high = np.asarray(action_high, np.float32)
        self.rollout = Rollout(s.n_steps, envs.n, obs_dim, act_dim)
        self.episodes = IntrinsicEpisodes(envs.n, intrinsic, w_task, w_intrinsic, s.mi_epochs,
                                          s.mi_batch_episodes)
        self.num_timesteps = 0
        self.n_updates = 0
        self.n_episodes = 0   # episodes finished (SB3 engine: EpisodeRecorder.count)
        #: False while a rollout was cut short (reset, or on_step said stop) and not redone
        self.at_boundary = False
        self.ep_info: deque = deque(maxlen=s.stats_window_size)     # (return, length)
        self.ep_success: deque = deque(maxlen=s.stats_window_size)
        #: the most recent completed training episodes (raw states, clipped actions), for
        #: the evaluation's MI statistics (misc.run.metrics.EpisodeRecorder's maxlen)
        self.recent: deque = deque(maxlen=32)
        self._ep_states: List[List[np.ndarray]] = [[] for _ in range(envs.n)]
        self._ep_acts: List[List[np.ndarray]] = [[] for _ in range(envs.n)]
        self._last_obs: Optional[np.ndarray] = None
        self._last_raw: Optional[np.ndarray] = None
        self._last_starts: Optional[np.ndarray] = None
        self.timers = {"collect": 0.0, "intrinsic": 0.0, "update": 0.0}

    # -- helpers -------------------------------------------------------------------
    def normalize(self, raw: np.ndarray) -> np.ndarray:
        return self.norm.normalize(raw) if self.norm is not None else np.asarray(raw, np.float32)

    def predict(self, raw_obs: np.ndarray) -> np.ndarray:
        """Deterministic (mean) actions for raw observations (N, D), clipped to the bounds:
        SB3's ``predict(normalize_obs(obs), deterministic=True)``."""
        raw = np.asarray(raw_obs, np.float32)
        single = raw.ndim == 1
        mean, _ = self.ac.forward_np(self.normalize(raw.reshape(-1, self.obs_dim)), value=False)
        a = np.clip(mean, self.action_low, self.action_high)
        return a[0] if single else a

    def reset(self, seeds: Optional[Sequence[Optional[int]]] = None) -> None:
        """Reset the envs (VecNormalize.reset: the statistics see the reset observations)."""
        raw = self.envs.reset(seeds)
        if self.norm is not None:
            self.norm.update(raw)
        self._last_raw = raw
        self._last_obs = self.normalize(raw)
        self._last_starts = np.ones(self.envs.n, bool)
        self.episodes.reset_episodes()
        self._ep_states = [[] for _ in range(self.envs.n)]
        self._ep_acts = [[] for _ in range(self.envs.n)]

    # -- one rollout ---------------------------------------------------------------
    def collect_rollout(self, on_step: Optional[Callable[[], bool]] = None) -> bool:
        """SB3's ``collect_rollouts`` (then the intrinsic reward and GAE). ``on_step()`` is
        called after every env step (``num_timesteps`` already counted); when it returns
        False the rollout stops there and False is returned (the partial rollout is not
        used, as in SB3)."""
        t_start = time.perf_counter()
        if self._last_obs is None:
            raise RuntimeError("reset() first")
        self.at_boundary = False
        ro, ac, s, envs = self.rollout, self.ac, self.s, self.envs
        ac.refresh()
        low, high = self.action_low, self.action_high
        norm = self.norm
        recent, ep_states, ep_acts = self.recent, self._ep_states, self._ep_acts
        first_starts = self._last_starts
        ro.raw_states[0] = self._last_raw
        ends = []        # (t, env, terminal raw obs)
        bootstraps = []  # (t, env, normalised terminal obs) of the timeouts
        for t in range(s.n_steps):
            obs = self._last_obs
            mean = ac.forward_np(obs, value=False)[0]
            actions = ac.sample_np(mean)
            clipped = np.minimum(np.maximum(actions, low), high)  # np.clip's result
            raw_new, task_r, dones, timeouts, finished = envs.step(clipped)
            self.num_timesteps += envs.n
            if norm is not None:
                norm.update(raw_new)
            new_obs = self.normalize(raw_new)
            for i, term, ret, length, info in finished:
                ends.append((t, i, term))
                if timeouts[i]:  # SB3's timeout bootstrap, on V(normalised terminal obs)
                    bootstraps.append((t, i, self.normalize(term[None])[0]))
                self.n_episodes += 1
                self.ep_info.append((round(ret, 6), length))
                if info.get("is_success") is not None:
                    self.ep_success.append(info["is_success"])
            ro.observations[t] = obs
            ro.actions[t] = actions
            ro.means[t] = mean
            ro.raw_states[t + 1] = raw_new
            ro.env_actions[t] = clipped
            ro.task_rewards[t] = task_r
            ro.dones[t] = dones
            last_raw = self._last_raw
            for i in range(envs.n):  # the recent-episode record (misc.run.metrics.EpisodeRecorder)
                ep_states[i].append(last_raw[i])
                ep_acts[i].append(clipped[i])
            for i, term, _, _, _ in finished:
                recent.append((np.stack(ep_states[i] + [term]), np.stack(ep_acts[i])))
                ep_states[i], ep_acts[i] = [], []
            self._last_obs, self._last_raw, self._last_starts = new_obs, raw_new, dones
            if on_step is not None and not on_step():
                self.timers["collect"] += time.perf_counter() - t_start
                return False
        # the values and log-probabilities of the rollout's steps, all at once (the policy
        # did not change during it: the same numbers as step by step)
        T, N = s.n_steps, envs.n
        ro.values[:] = ac.forward_np(ro.observations.reshape(T * N, -1), mean=False)[1].reshape(T, N)
        ro.log_probs[:] = ac.log_prob_np(ro.actions, ro.means)
        # what SB3 stores step by step, from what was kept: the next states (terminal
        # observations where episodes ended), the rewards (+ gamma * V(terminal) on
        # timeouts, float32 as SB3 adds it), the episode starts
        ro.raw_next_obs[:] = ro.raw_states[1:]
        for t, i, term in ends:
            ro.raw_next_obs[t, i] = term
        ro.rewards[:] = ro.task_rewards
        if bootstraps:
            v_term = ac.forward_np(np.stack([o for _, _, o in bootstraps]), mean=False)[1]
            for (t, i, _), v in zip(bootstraps, v_term):
                ro.rewards[t, i] += s.gamma * v
        ro.episode_starts[0] = first_starts
        ro.episode_starts[1:] = ro.dones[:-1]
        _, last_values = ac.forward_np(self._last_obs, mean=False)
        t1 = time.perf_counter()
        self.timers["collect"] += t1 - t_start
        self.episodes.apply(ro)
        ro.advantages[:], ro.returns[:] = compute_gae(ro.rewards, ro.values, ro.episode_starts,
                                                      last_values, self._last_starts, s.gamma,
                                                      s.gae_lambda)
        self.timers["intrinsic"] += time.perf_counter() - t1
        self.at_boundary = True
        return True

    def train(self) -> Dict[str, float]:
        t0 = time.perf_counter()
        stats = ppo_update(self.ac, self.rollout, self.s)
        self.n_updates += stats.pop("n_updates")
        stats["n_updates"] = self.n_updates
        self.timers["update"] += time.perf_counter() - t0
        return stats

    def recent_batch(self) -> Optional[Tuple[np.ndarray, np.ndarray]]:
        """The recent training episodes of the most common length (EpisodeRecorder.batch)."""
        if not self.recent:
            return None
        lengths = [len(e[1]) for e in self.recent]
        T = max(set(lengths), key=lengths.count)
        eps = [e for e in self.recent if len(e[1]) == T]
        return np.stack([e[0] for e in eps]), np.stack([e[1] for e in eps])

    # -- state ---------------------------------------------------------------------
    def state_dict(self) -> Dict[str, Any]:
        """Tensors and plain values only (``torch.load(weights_only=True)``)."""
        return {"policy": self.ac.state_dict(), "optimizer": self.ac.optimizer.state_dict(),
                "normalizer": self.norm.state_dict() if self.norm is not None else None,
                "num_timesteps": int(self.num_timesteps), "n_updates": int(self.n_updates),
                "n_episodes": int(self.n_episodes),
                "ep_info": [list(e) for e in self.ep_info],
                "ep_success": [bool(e) for e in self.ep_success]}

    def load_state_dict(self, state: Dict[str, Any], optimizer: bool = True) -> None:
        self.ac.load_state_dict(state["policy"])
        if optimizer:
            self.ac.optimizer.load_state_dict(state["optimizer"])
        if self.norm is not None and state.get("normalizer") is not None:
            self.norm.load_state_dict(state["normalizer"])
        self.num_timesteps = int(state.get("num_timesteps", 0))
        self.n_updates = int(state.get("n_updates", 0))
        self.n_episodes = int(state.get("n_episodes", 0))
        self.ep_info.clear()
        self.ep_info.extend((float(r), int(n)) for r, n in state.get("ep_info", []))
        self.ep_success.clear()
        self.ep_success.extend(bool(v) for v in state.get("ep_success", []))
        self.ac.refresh()


def rng_state() -> Dict[str, Any]:
    """torch's and numpy's global generators (what the algorithm draws from), as tensors
    and plain values."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    return {"torch": torch.get_rng_state(), "np_keys": torch.from_numpy(keys.astype(np.int64)),
            "np_pos": int(pos), "np_has_gauss": int(has_gauss), "np_cached": float(cached),
            "np_kind": str(kind)}


def set_rng_state(state: Dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state((state["np_kind"], state["np_keys"].numpy().astype(np.uint32),
                         int(state["np_pos"]), int(state["np_has_gauss"]), float(state["np_cached"])))


__all__ = ["PPOSettings", "ActorCritic", "ObsNormalizer", "FlatVecEnv", "Rollout", "compute_gae",
           "explained_variance", "IntrinsicEpisodes", "ppo_update", "LeanPPO", "UnsupportedSetting",
           "rng_state", "set_rng_state", "ACTIVATIONS"]
