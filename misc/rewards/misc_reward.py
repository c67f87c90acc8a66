"""MISC: the mutual-information state-control intrinsic reward (MINE estimator).

For every goal state s^g_i of an :class:`~misc.estimators.objective.Objective` a statistics network
T_i(s^c, s^g_i) is trained to maximise the Donsker-Varadhan bound over whole trajectories
(marginals by shuffling time within each trajectory, see :mod:`misc.estimators.mine`). The reward of
a transition ``(s_t, a_t, s_t+1)`` is, per goal state, the pair surrogate (the bound over
``{s_t, s_t+1}`` with the swap permutation), times ``alpha``, clipped to ``clip``, summed
over goal states.

``action`` as controllable state (empowerment-like ablation, ``action:ball_pos``): action
``a_t`` is paired with the goal state it produced, ``s^g_t+1`` (also in the
whole-trajectory bound, see :meth:`Objective.split_trajectories`). A transition holds one
action only, so the state objectives' pair surrogate does not apply as is (with ``a_t``
on both sides the swapped pairs equal the joint pairs and the value is always <= 0).
The per-transition value is the same construction on what the transition does hold --
one joint sample ``(c_t, s^g_t+1)``, ``c_t = a_t`` (plus any state fields, from
``s_t+1``), and the goal state's two values ``{s^g_t, s^g_t+1}`` as the sample of its
marginal -- i.e. the DV bound of that two-point empirical distribution
(:func:`action_pair_mi`)::

    T(c_t, s^g_t+1) - log(0.5 (exp T(c_t, s^g_t) + exp T(c_t, s^g_t+1)))

It asks how much better ``a_t`` explains the goal state it led to than the one it
started from. Like the state pair surrogate it needs no statistics of the latest update
and is exactly 0 when the goal state does not change (a static object earns nothing,
whatever T has learned), < log 2 always, and positive only where T scores the produced
goal state above the previous one. (It is also the two-sample InfoNCE bound with the
previous goal state as the negative.) The earlier pointwise form
``T(a_t, s^g_t+1) - log Z`` with ``Z`` the batch denominator of the latest update gave
static goal states a mean reward of ~0.45 (alpha 5000, clip [0, 1]) because ``T`` of a
static pair need not sit at ``log Z``. ``_last_den`` (that denominator) is still
recorded and saved, for the state format, but no reward uses it.

All inputs are flat, raw (un-normalised) state vectors laid out as ``objective.layout``;
numpy arrays or torch tensors of any float dtype are accepted and NaN/inf raise.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np
import torch

from bullet_envs.layout import ObsLayout
from misc.estimators.mine import (StatisticsNetwork, dv_backward, dv_terms, fused_supported, pair_mi,
                       within_permutations)
from misc.estimators.objective import Objective
from misc.core.presets import PAPER_MISC
from misc.rewards.base import IntrinsicReward
from misc.rewards.common import ObjectiveInputs, SettingsMixin, save_state

FORMAT = "misc-reward-v1"
PRIORITY_CLIP = 2e-4  # MISC-p: per-transition MI clipped to [0, 2e-4] before summing


class MISCReward(SettingsMixin, ObjectiveInputs, IntrinsicReward):
    """MISC intrinsic reward.

    Args:
        objective: which state is controllable and which are goal states.
        alpha: reward scale (original 5000).
        clip: ``(low, high)`` clip of ``alpha * MI`` per goal state (original ``(0, 1)``);
            ``None`` for no clipping.
        hidden: hidden widths of each statistics network (original ``(128,)``).
        lr: Adam learning rate (original 1e-3).
        bias_correction: MINE's moving-average correction of the denominator's gradient
            (off in the original).
        ema_rate: rate of the moving average of the denominator used by the bias
            correction.
        device: torch device of the networks and computations.
        seed: seeds the network initialisation and the permutation generator (the
            global torch RNG is left untouched).
        activation: hidden activation of the statistics networks.
        chunk_size: :meth:`reward` processes at most this many transitions at a time.
            Default (``None``): 2048 on CPU, where activations that stay in cache were 5-15x
            faster than 65536-row chunks in benchmarks/reward_throughput.py, and 262144 on
            GPU. Also bounds peak memory for very large batches.
    """

    def __init__(self, objective: Objective, alpha: float = PAPER_MISC["alpha"],
                 clip: Optional[Tuple[float, float]] = tuple(PAPER_MISC["clip"]),
                 hidden: Sequence[int] = tuple(PAPER_MISC["hidden"]),
                 lr: float = PAPER_MISC["lr"],
                 bias_correction: bool = PAPER_MISC["bias_correction"],
                 ema_rate: float = PAPER_MISC["ema_rate"],
                 device="cpu", seed: int = 0, activation: str = PAPER_MISC["activation"],
                 chunk_size: Optional[int] = None):
        if not isinstance(objective, Objective):
            raise TypeError(f"objective must be a misc.estimators.objective.Objective, got "
                            f"{type(objective).__name__} (use Objective.parse(spec, layout))")
        if not (math.isfinite(float(alpha)) and float(alpha) > 0):
            raise ValueError(f"alpha must be a positive finite number, got {alpha}")
        if clip is not None:
            if len(clip) != 2 or not float(clip[0]) <= float(clip[1]):
                raise ValueError(f"clip must be (low, high) with low <= high, got {clip}")
            clip = (float(clip[0]), float(clip[1]))
        if not 0.0 < float(ema_rate) <= 1.0:
            raise ValueError(f"ema_rate must be in (0, 1], got {ema_rate}")
        if not (math.isfinite(float(lr)) and float(lr) > 0):
            raise ValueError(f"lr must be a positive finite number, got {lr}")
        self.device = torch.device(device)
        if chunk_size is None:
            chunk_size = 2048 if self.device.type == "cpu" else 1 << 18
        if int(chunk_size) <= 0:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        self.objective = objective
        self.alpha = float(alpha)
        self.clip = clip
        self.hidden = tuple(int(h) for h in hidden)
        self.lr = float(lr)
        self.bias_correction = bool(bias_correction)
        self.ema_rate = float(ema_rate)
        self.seed = int(seed)
        self.activation = activation
        self.chunk_size = int(chunk_size)
        self.frozen = False
        self.n_updates = 0

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.nets = torch.nn.ModuleList(
                StatisticsNetwork(objective.controllable_dim, gd, self.hidden, activation)
                for gd in objective.goal_dims).to(self.device)
        self.optimizer = torch.optim.Adam(self.nets.parameters(), lr=self.lr)
        self._gen = torch.Generator(device=self.device)
        self._gen.manual_seed(self.seed)
        # Moving average of the batch-mean DV denominator mean_t exp T(c_t, g_pi(t)), per
        # goal state; NaN until the first update.
        self._ema = torch.full((objective.n_goals,), float("nan"), device=self.device)
        # The same batch-mean denominator from the latest update alone (saved; unused by rewards).
        self._last_den = torch.full((objective.n_goals,), float("nan"), device=self.device)

    # ------------------------------------------------------------------ helpers
    @property
    def n_goals(self) -> int:
        return self.objective.n_goals

    #: constructor arguments that define the estimator (saved with it); ``device`` and
    #: ``chunk_size`` only say where and in what pieces it is evaluated
    SETTINGS = ("alpha", "clip", "hidden", "lr", "bias_correction", "ema_rate", "seed",
                "activation")


    def _trajectory_inputs(self, trajectories, traj_actions):
        tr = self._tensor(trajectories, "trajectories", 3, self.objective.obs_dim)
        acts = None
        if self.objective.uses_action:
            acts = self._tensor(traj_actions, "traj_actions", 3, self.objective.action_dim)
            if acts.shape[:2] != (tr.shape[0], tr.shape[1] - 1):
                raise ValueError(f"traj_actions must be (B, T, act_dim) for trajectories "
                                 f"(B, T+1, obs_dim); got {tuple(acts.shape)} and {tuple(tr.shape)}")
        length = tr.shape[1] - 1 if self.objective.uses_action else tr.shape[1]
        if length < 2 or tr.shape[0] < 1:
            raise ValueError(f"the trajectory bound needs at least one trajectory with 2 "
                             f"states to shuffle (2 transitions for 'action' objectives); "
                             f"got trajectories of shape {tuple(tr.shape)}")
        return tr, acts

    def _transition_mi_t(self, o, o1, a) -> torch.Tensor:
        """(N, n_goals) float32 tensor of unscaled per-goal transition MI (no grad)."""
        obj = self.objective
        out = torch.empty((o.shape[0], obj.n_goals), dtype=torch.float32, device=self.device)
        with torch.inference_mode():
            for start in range(0, o.shape[0], self.chunk_size):
                sl = slice(start, start + self.chunk_size)
                if obj.uses_action:
                    c = obj.controllable_state(o1[sl], a[sl])
                    for i, (net, g0, g1) in enumerate(zip(self.nets, obj.goal_states(o[sl]),
                                                          obj.goal_states(o1[sl]))):
                        out[sl, i] = action_pair_mi(net, c, g0, g1)
                else:
                    c0, g0s = obj.split(o[sl])
                    c1, g1s = obj.split(o1[sl])
                    for i, (net, g0, g1) in enumerate(zip(self.nets, g0s, g1s)):
                        out[sl, i] = pair_mi(net, c0, g0, c1, g1)
        return out

    # -------------------------------------------------------------- interface
    def transition_mi(self, obs, next_obs, actions=None) -> np.ndarray:
        """Unscaled, unclipped per-goal MI value of each transition: ``(N, n_goals)``
        float32 (nats). Inputs ``obs``/``next_obs`` ``(N, obs_dim)``, ``actions``
        ``(N, act_dim)`` (used only by ``action`` objectives)."""
        o, o1, a = self._transition_inputs(obs, next_obs, actions)
        return self._transition_mi_t(o, o1, a).cpu().numpy()

    def reward(self, obs, next_obs, actions=None) -> np.ndarray:
        """MISC reward ``(N,)`` float32: per goal ``clip(alpha * transition_mi)``, summed
        over goal states. No gradient, no change of state."""
        o, o1, a = self._transition_inputs(obs, next_obs, actions)
        mi = self._transition_mi_t(o, o1, a)
        mi.mul_(self.alpha)
        if self.clip is not None:
            mi.clamp_(self.clip[0], self.clip[1])
        return mi.sum(dim=1).cpu().numpy()

    def episode_priorities(self, trajectories, traj_actions=None) -> np.ndarray:
        """MISC-p priorities ``(B,)`` float32 of ``trajectories (B, T+1, obs_dim)`` (actions
        ``(B, T, act_dim)``): sum over t (and goal states) of the transition MI clipped to
        ``[0, 2e-4]``."""
        tr = self._tensor(trajectories, "trajectories", 3, self.objective.obs_dim)
        b, t1, d = tr.shape
        if t1 < 2:
            raise ValueError(f"an episode needs at least 2 states, got shape {tuple(tr.shape)}")
        acts = None
        if self.objective.uses_action:
            acts = self._tensor(traj_actions, "traj_actions", 3, self.objective.action_dim)
            if acts.shape[:2] != (b, t1 - 1):
                raise ValueError(f"traj_actions must be (B, T, act_dim) = ({b}, {t1 - 1}, "
                                 f"act_dim), got {tuple(acts.shape)}")
            acts = acts.reshape(b * (t1 - 1), -1)
        mi = self._transition_mi_t(tr[:, :-1].reshape(-1, d), tr[:, 1:].reshape(-1, d), acts)
        return mi.clamp_(0.0, PRIORITY_CLIP).reshape(b, -1).sum(dim=1).cpu().numpy()

    def episode_priority(self, trajectory, actions=None) -> float:
        """MISC-p priority of one episode ``(T+1, obs_dim)`` with actions ``(T, act_dim)``."""
        tr = torch.as_tensor(trajectory, dtype=torch.float32)
        if tr.dim() != 2:
            raise ValueError(f"trajectory: expected shape (T+1, obs_dim), got {tuple(tr.shape)}")
        acts = None if actions is None else torch.as_tensor(actions, dtype=torch.float32)[None]
        if acts is not None and acts.dim() != 3:
            raise ValueError(f"actions: expected shape (T, act_dim), got {tuple(acts.shape[1:])}")
        return float(self.episode_priorities(tr[None], acts)[0])

    def _bounds(self, tr, acts, gen, grad: bool):
        """Per-goal ``(joint (B,), log_den (B,))`` on whole trajectories."""
        c, gs = self.objective.split_trajectories(tr, acts)
        perm = within_permutations(c.shape[0], c.shape[1], gen, self.device)
        with torch.set_grad_enabled(grad):
            return [dv_terms(net, c, g, perm) for net, g in zip(self.nets, gs)]

    def goal_mi_estimates(self, trajectories, traj_actions=None) -> np.ndarray:
        """Whole-trajectory DV bound per goal state, batch mean: ``(n_goals,)`` float
        (nats). No gradient; a fixed permutation seed, so the same data give the same
        value and the training generator is not advanced."""
        tr, acts = self._trajectory_inputs(trajectories, traj_actions)
        gen = torch.Generator(device=self.device)
        gen.manual_seed(self.seed + 7919)
        terms = self._bounds(tr, acts, gen, grad=False)
        return np.array([float((j - ld).mean()) for j, ld in terms])

    def mi_estimate(self, trajectories, traj_actions=None) -> float:
        """The whole-trajectory DV bound on ``trajectories (B, T+1, obs_dim)``, batch mean,
        summed over goal states (nats). No gradient, no change of state."""
        return float(self.goal_mi_estimates(trajectories, traj_actions).sum())

    def update(self, trajectories, traj_actions=None) -> Dict[str, float]:
        """One Adam step maximising the batch mean of the whole-trajectory DV bound,
        summed over goal states.

        Args:
            trajectories: ``(B, T+1, obs_dim)`` whole episodes (raw state vectors).
            traj_actions: ``(B, T, act_dim)`` (used only by ``action`` objectives).

        Returns:
            ``{"mi_loss", "mi_estimate"}``: the estimate (nats) on this batch before the
            step, and the minimised loss (``-mi_estimate`` without bias correction, MINE's
            corrected surrogate with it). A frozen reward makes no step and returns
            ``{"mi_estimate"}`` only.
        """
        if self.frozen:
            return {"mi_estimate": self.mi_estimate(trajectories, traj_actions)}
        tr, acts = self._trajectory_inputs(trajectories, traj_actions)
        if not self.bias_correction and all(fused_supported(net) for net in self.nets):
            return self._fused_update(tr, acts)
        terms = self._bounds(tr, acts, self._gen, grad=True)
        loss = torch.zeros((), device=self.device)
        estimate = 0.0
        for i, (joint, log_den) in enumerate(terms):
            estimate += float((joint - log_den).mean().detach())
            with torch.no_grad():
                den = torch.exp(log_den).mean()
                self._last_den[i] = den
                prev = self._ema[i]
                self._ema[i] = den if torch.isnan(prev) else (1 - self.ema_rate) * prev + self.ema_rate * den
            if self.bias_correction:
                # MINE: d/dphi log Z ~ (dZ/dphi) / EMA(Z); the value is unchanged.
                loss = loss - (joint.mean() - torch.exp(log_den).mean() / self._ema[i].detach())
            else:
                loss = loss - (joint - log_den).mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.n_updates += 1
        return {"mi_loss": float(loss.detach()), "mi_estimate": estimate}

    def _fused_update(self, tr, acts) -> Dict[str, float]:
        """:meth:`update` without autograd (misc.estimators.mine.dv_backward): the same step, the same
        permutations, about 4x faster on CPU for the paper's one-layer network."""
        c, gs = self.objective.split_trajectories(tr, acts)
        perm = within_permutations(c.shape[0], c.shape[1], self._gen, self.device)
        self.optimizer.zero_grad(set_to_none=True)
        estimate = 0.0
        for i, (net, g) in enumerate(zip(self.nets, gs)):
            est, den = dv_backward(net, c, g, perm)
            estimate += est
            self._last_den[i] = den
            prev = self._ema[i]
            self._ema[i] = den if torch.isnan(prev) else (1 - self.ema_rate) * prev + self.ema_rate * den
        self.optimizer.step()
        self.n_updates += 1
        return {"mi_loss": -estimate, "mi_estimate": estimate}

    # ------------------------------------------------------------ persistence
    def _sizes(self) -> Dict[str, Any]:
        o = self.objective
        return {"spec": o.spec, "obs_dim": o.obs_dim, "action_dim": o.action_dim,
                "controllable_dim": o.controllable_dim, "goal_dims": list(o.goal_dims),
                "hidden": list(self.hidden), "activation": self.activation}

    def state_dict(self) -> Dict[str, Any]:
        """Everything needed to restore the estimator: weights, optimiser, moving average,
        permutation generator, update count, hyper-parameters and the objective's spec
        and input sizes."""
        return {
            "format": FORMAT,
            **self._sizes(),
            "alpha": self.alpha, "clip": None if self.clip is None else list(self.clip),
            "lr": self.lr, "bias_correction": self.bias_correction, "ema_rate": self.ema_rate,
            "seed": self.seed,
            "nets": [net.state_dict() for net in self.nets],
            "optimizer": self.optimizer.state_dict(),
            "ema": self._ema.detach().cpu().clone(),
            "last_den": self._last_den.detach().cpu().clone(),
            "generator": self._gen.get_state(),
            "n_updates": self.n_updates,
        }

    def load_state_dict(self, state: Dict[str, Any]) -> None:
        """Restore weights, optimiser, moving average and generator from
        :meth:`state_dict`. The objective spec and input sizes must match (ValueError
        naming what differs); this object's alpha/clip/lr and frozen flag are kept."""
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise ValueError(f"not a MISCReward state (expected format {FORMAT!r}, got "
                             f"{state.get('format') if isinstance(state, dict) else type(state).__name__!r})")
        mine = self._sizes()
        diffs = [f"{k}: saved {state.get(k)!r}, this estimator {v!r}"
                 for k, v in mine.items() if _norm(state.get(k)) != _norm(v)]
        if diffs:
            raise ValueError("saved MISC estimator does not fit this one: " + "; ".join(diffs))
        for net, sd in zip(self.nets, state["nets"]):
            net.load_state_dict(sd)
        self.optimizer.load_state_dict(state["optimizer"])
        self._ema = torch.as_tensor(state["ema"], dtype=torch.float32).to(self.device).clone()
        self._last_den = torch.as_tensor(state["last_den"], dtype=torch.float32).to(self.device).clone()
        try:
            self._gen.set_state(state["generator"])
        except (RuntimeError, TypeError, ValueError):
            # e.g. a CPU generator state loaded onto CUDA: the formats differ. Permutations
            # stay reproducible, just not the same stream as the saving run.
            self._gen.manual_seed(self.seed + int(state["n_updates"]))
        self.n_updates = int(state["n_updates"])

    def save(self, path) -> Path:
        """Write :meth:`state_dict` to ``path`` atomically (temp file + ``os.replace``)."""
        return save_state(self.state_dict(), path)

    @classmethod
    def load(cls, path, layout: ObsLayout, action_dim: Optional[int] = None,
             **overrides) -> "MISCReward":
        """Load an estimator written by :meth:`save`, binding its objective spec to
        ``layout``. ``overrides`` replace saved constructor arguments (e.g. ``device``,
        ``alpha``, ``clip``). The result is not frozen; call :meth:`freeze` for MISC-r/-p.

        Raises:
            FileNotFoundError: ``path`` does not exist.
            ValueError: the file is corrupt / not an estimator, or its objective does not
                fit ``layout`` (unknown names or different sizes).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"MISC estimator file not found: {path}")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # truncated, not a torch file, ...
            raise ValueError(f"cannot read MISC estimator file {path}: corrupt or not an "
                             f"estimator ({type(e).__name__}: {e})") from None
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise ValueError(f"{path} is not a MISC estimator file (format {FORMAT!r})")
        if action_dim is None:
            action_dim = state.get("action_dim")
        try:
            objective = Objective.parse(state["spec"], layout, action_dim)
        except ValueError as e:
            raise ValueError(f"estimator {path} (objective {state['spec']!r}) does not fit "
                             f"this layout: {e}") from None
        kwargs = dict(alpha=state["alpha"], clip=state["clip"], hidden=tuple(state["hidden"]),
                      lr=state["lr"], bias_correction=state["bias_correction"],
                      ema_rate=state["ema_rate"], seed=state["seed"],
                      activation=state["activation"])
        kwargs.update(overrides)
        est = cls(objective, **kwargs)
        try:
            est.load_state_dict(state)
        except ValueError as e:
            raise ValueError(f"estimator {path}: {e}") from None
        return est


def action_pair_mi(net: StatisticsNetwork, c: torch.Tensor, g0: torch.Tensor,
                   g1: torch.Tensor) -> torch.Tensor:
    """Transition value ``(N,)`` (nats) of an ``action`` objective: the DV bound on the
    transition with the joint pair ``(c, g1)`` and the goal state's marginal taken from the
    transition's two goal states ``{g0, g1}`` (module docstring)::

        T(c, g1) - log(0.5 (exp T(c, g0) + exp T(c, g1))) = x - log cosh(x),
        x = (T(c, g1) - T(c, g0)) / 2

    ``c`` is the controllable state of ``s_t+1`` with ``a_t``, ``g0``/``g1`` the goal state
    of ``s_t``/``s_t+1``. In ``(-inf, log 2)``; exactly 0 when ``g0 == g1`` (both T values
    are computed alike, so x is 0 bit for bit)."""
    hc = net.project_c(c)
    x = 0.5 * (net.head(hc + net.project_g(g1)) - net.head(hc + net.project_g(g0)))
    return x - torch.log(torch.cosh(x))   # |x| < 1: cosh is safe


def _norm(v):
    """Compare lists/tuples alike in size checks."""
    if isinstance(v, (list, tuple)):
        return [_norm(x) for x in v]
    return v
