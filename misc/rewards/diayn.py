"""DIAYN: skills told apart by the states they reach (Eysenbach et al. 2018, "Diversity
is all you need: learning skills without a reward function").

A skill ``z ~ p(z)``, uniform over ``K = n_skills`` skills, is drawn once per episode and
fed to the policy as a one-hot code appended to its state
(:class:`bullet_envs.skills.SkillWrapper`, which ``misc train`` puts on every env of a run
of this method: the spec's ``wrap_env``). A discriminator ``q(z | s)`` (an MLP with a
softmax over the K skills) learns by cross-entropy which skill produced a state, and the
policy is paid for being recognisable::

    r_t = scale * (log q(z | s_t+1) - log p(z)),      log p(z) = -log K

The mean reward is the variational lower bound ``H(Z) - H(Z | S) <= I(Z; S)``: it is
``log K`` (times ``scale``) when the discriminator tells every skill apart and about 0 when
skills are indistinguishable (``q`` then outputs ``1/K``). ``z`` is read from the ``skill``
slice of ``next_obs``, so the reward needs nothing but the transition.

As in the MISC paper, the discriminator sees only the goal state, ``q(z | s^g)``:
``state`` names the slices (default ``None``: the goal side of the run's objective, i.e.
``object_pos`` on Fetch and ``ball_pos`` on PlayGround). The MISC code used 2, 3 or 5
skills with reward scales 1, 0.75 and 0.5; taking those in order (our reading: 2 skills
at scale 1, 3 at 0.75, 5 at 0.5), the defaults are its 5 skills at scale 0.5 (the
original DIAYN used 50 on its locomotion tasks). Hidden layers (300, 300), Adam at 3e-4
and 128 states per update are the original DIAYN code's (its ``layer_size``, ``lr`` and
``batch_size``).

Our choices: the discriminator's inputs are standardised by the running mean and std of
the states it has been trained on (``normalize``; std floor 0.01, clipped to +-5, the
project's observation normaliser :class:`misc.estimators.normalizer.Normalizer`): object
positions differ by centimetres on top of an offset of a metre, which a raw-input MLP
resolves only slowly. It is trained on the next states ``s_1 .. s_T`` of the given
episodes (the states the reward scores), ``batch_size`` of them drawn without
replacement per update. ``reward()`` checks that the skill slice is a one-hot code (an
env without :class:`SkillWrapper`, or normalised observations, is an error rather than a
wrong reward).

MISC+DIAYN (``--reward misc+diayn --policy-from MISC_RUN``, :mod:`misc.run.skills`): the
policy of a MISC run, widened with zero weights for the skill inputs, fine-tuned on this
reward; ``w_misc > 0`` adds that run's frozen MISC reward with weight ``w_misc`` (default
0: the MISC paper's MISC+DIAYN fine-tunes with DIAYN, "optionally MISC too").
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F

from bullet_envs.layout import ObsLayout
from bullet_envs.skills import SKILL, SkillWrapper, check_n_skills
from misc.estimators.normalizer import Normalizer
from misc.rewards.base import IntrinsicReward
from misc.rewards.common import (check_saved, checked, default_chunk, finite_float, mlp,
                                 positive_int, restore_generator, select_state, take, widths)
from misc.rewards.registry import BuildContext, RewardSpec, register_spec

FORMAT = "diayn-reward-v1"
NORM_EPS, NORM_CLIP = 0.01, 5.0       # std floor and clip of the discriminator's inputs


def _n_skills(value) -> int:
    try:
        return check_n_skills(value)
    except ValueError as e:
        raise ValueError(f"DIAYN {e}") from None


class DIAYNReward(IntrinsicReward):
    """The DIAYN reward and its discriminator (module docstring).

    Args:
        layout: the flat state's layout, ending in a ``("skill", n_skills)`` field
            (:attr:`SkillWrapper.obs_layout`).
        n_skills: K >= 2 (must equal the size of the layout's skill slice).
        state: ``'+'``-joined slice names the discriminator sees (``None``: every field
            but the skill); the skill slice itself is refused.
        hidden: hidden widths of the discriminator (ReLU).
        lr: Adam learning rate.
        scale: reward multiplier.
        batch_size: states per update (``None``: every next state of the given episodes).
        normalize: standardise the discriminator's inputs by running statistics.
        extra, w_extra: an optional frozen intrinsic reward on the state *without* the
            skill (MISC+DIAYN: the MISC run's estimator) added with weight ``w_extra``.
        seed: initialisation and minibatch draws (global RNG untouched).
        device, chunk_size: where and in what pieces :meth:`reward` runs.
    """

    SETTINGS = ("n_skills", "state", "hidden", "lr", "scale", "batch_size", "normalize", "seed")

    def __init__(self, layout: ObsLayout, n_skills: int = 5, state: Optional[str] = None,
                 hidden: Sequence[int] = (300, 300), lr: float = 3e-4, scale: float = 0.5,
                 batch_size: Optional[int] = 128, normalize: bool = True,
                 extra: Optional[IntrinsicReward] = None,
                 w_extra: float = 0.0, seed: int = 0, device="cpu",
                 chunk_size: Optional[int] = None):
        self.n_skills = _n_skills(n_skills)
        if not isinstance(layout, ObsLayout):
            raise ValueError(f"DIAYN needs the env's obs_layout (an ObsLayout), got "
                             f"{type(layout).__name__}")
        if SKILL not in layout:
            raise ValueError(f"DIAYN needs a 'skill' slice in the observation (layout: "
                             f"{', '.join(layout.names)}); wrap the env with "
                             f"bullet_envs.skills.SkillWrapper(env, n_skills) (misc train "
                             f"--reward diayn does this)")
        k = layout.slice(SKILL)
        if k.stop - k.start != self.n_skills:
            raise ValueError(f"DIAYN n_skills = {self.n_skills} but the observation's skill "
                             f"slice has {k.stop - k.start} entries")
        if k.stop != layout.size:
            raise ValueError("DIAYN: the skill must be the last slice of the layout")
        if state is None:
            state = "+".join(n for n in layout.names if n != SKILL)
        self.state_names, self._index, self.state_dim = select_state(layout, state, "DIAYN state")
        if SKILL in self.state_names:
            raise ValueError("DIAYN state must not include the skill slice: the discriminator "
                             "would read the answer off its input")
        self.layout, self.obs_dim = layout, layout.size
        self._skill = k
        self.base_dim = k.start
        self.state = "+".join(self.state_names)
        self.hidden = widths(hidden, "DIAYN hidden")
        self.lr = finite_float(lr, "DIAYN lr", 0.0, low_open=True)
        self.scale = finite_float(scale, "DIAYN scale")
        self.batch_size = None if batch_size is None else positive_int(batch_size,
                                                                        "DIAYN batch_size")
        if not isinstance(normalize, (bool, np.bool_)):
            raise ValueError(f"DIAYN normalize must be true or false, got {normalize!r}")
        self.normalize = bool(normalize)
        self.w_extra = finite_float(w_extra, "DIAYN w_extra")
        if extra is not None and not getattr(extra, "frozen", False):
            raise ValueError("DIAYN extra reward must be frozen")
        self.extra = extra
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"DIAYN seed must be an int, got {seed!r}")
        self.seed = int(seed)
        self.device = torch.device(device)
        self.chunk_size = default_chunk(self.device, chunk_size)
        if isinstance(self._index, torch.Tensor):
            self._index = self._index.to(self.device)
        self.log_p = -math.log(self.n_skills)
        self.frozen = False
        self.n_updates = 0
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.discriminator = mlp((self.state_dim, *self.hidden, self.n_skills)).to(self.device)
        self.optimizer = torch.optim.Adam(self.discriminator.parameters(), lr=self.lr)
        self.norm = Normalizer(self.state_dim, eps=NORM_EPS, clip=NORM_CLIP, device=self.device)
        self._gen = torch.Generator(device=self.device)
        self._gen.manual_seed(self.seed)

    def settings(self) -> Dict[str, Any]:
        return {k: getattr(self, k) for k in self.SETTINGS}

    # ----------------------------------------------------------------------- inputs
    def _skills(self, x: torch.Tensor, name: str) -> torch.Tensor:
        """The skill index of each row of ``x (N, obs_dim)``; ValueError unless the skill
        slice is a one-hot code."""
        code = x[..., self._skill]
        if not bool(((code == 0) | (code == 1)).all()) or not bool((code.sum(-1) == 1).all()):
            raise ValueError(f"DIAYN: the skill slice of {name} is not a one-hot code (an env "
                             "without bullet_envs.skills.SkillWrapper, or normalised "
                             "observations?)")
        return code.argmax(dim=-1)

    def _inputs(self, x: torch.Tensor) -> torch.Tensor:
        """The discriminator's input for flat states ``x``: the state slices, standardised."""
        s = take(x, self._index)
        return self.norm.normalize_t(s) if self.normalize else s

    def _states(self, trajectories) -> torch.Tensor:
        tr = checked(trajectories, "trajectories", 3, self.obs_dim, self.device)
        if tr.shape[1] < 2:
            raise ValueError(f"trajectories must be (B, T+1, {self.obs_dim}) with T >= 1, got "
                             f"{tuple(tr.shape)}")
        return tr[:, 1:].reshape(-1, self.obs_dim)

    # ---------------------------------------------------------------- the estimates
    def log_q(self, states) -> np.ndarray:
        """``log q(. | s)`` for flat states ``(N, obs_dim)``: ``(N, K)`` (no gradient)."""
        x = checked(states, "states", 2, self.obs_dim, self.device)
        with torch.inference_mode():
            return F.log_softmax(self.discriminator(self._inputs(x)), dim=-1).cpu().numpy()

    def _log_q_z(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        out = torch.empty(x.shape[0], dtype=torch.float32, device=self.device)
        with torch.inference_mode():
            for start in range(0, x.shape[0], self.chunk_size):
                sl = slice(start, start + self.chunk_size)
                logits = self.discriminator(self._inputs(x[sl]))
                out[sl] = F.log_softmax(logits, dim=-1).gather(1, z[sl, None]).squeeze(1)
        return out

    def discriminability(self, states) -> float:
        """``mean(log q(z | s)) + log K`` over flat states ``(N, obs_dim)`` with their
        own skills: the lower bound on ``I(Z; S)`` (nats, no scale)."""
        x = checked(states, "states", 2, self.obs_dim, self.device)
        return float(self._log_q_z(x, self._skills(x, "states")).mean()) - self.log_p

    def accuracy(self, states) -> float:
        """Fraction of flat states ``(N, obs_dim)`` whose skill is q's most likely one."""
        x = checked(states, "states", 2, self.obs_dim, self.device)
        z = self._skills(x, "states")
        with torch.inference_mode():
            guess = self.discriminator(self._inputs(x)).argmax(dim=-1)
        return float((guess == z).float().mean())

    def mi_estimate(self, trajectories, traj_actions=None) -> float:
        """The lower bound on ``I(Z; S)`` over the next states of ``trajectories
        (B, T+1, obs_dim)`` (nats; eval.csv's ``mi_estimate`` column)."""
        return self.discriminability(self._states(trajectories).cpu().numpy())

    def reward(self, obs, next_obs, actions=None) -> np.ndarray:
        """``scale * (log q(z | s') - log p(z))`` (+ ``w_extra`` times the extra reward on
        the state without the skill), ``z`` from the skill slice of ``next_obs``. Shape
        (N,), float32; no gradient, no change of state."""
        o1 = checked(next_obs, "next_obs", 2, self.obs_dim, self.device)
        if obs is not None and len(obs) != o1.shape[0]:
            raise ValueError(f"obs and next_obs have different lengths: {len(obs)} vs "
                             f"{o1.shape[0]}")
        z = self._skills(o1, "next_obs")
        r = (self._log_q_z(o1, z) - self.log_p).mul_(self.scale).cpu().numpy()
        if self.extra is not None and self.w_extra:
            o = checked(obs, "obs", 2, self.obs_dim, self.device)
            a = None if actions is None else np.asarray(actions)
            r = r + self.w_extra * np.asarray(
                self.extra.reward(o[:, :self.base_dim].cpu().numpy(),
                                  o1[:, :self.base_dim].cpu().numpy(), a), np.float32)
        return r.astype(np.float32, copy=False)

    # --------------------------------------------------------------------- learning
    def update(self, trajectories, traj_actions=None) -> Dict[str, float]:
        """One Adam step on the cross-entropy of ``q(z | s)`` over the next states of
        ``trajectories (B, T+1, obs_dim)`` (``batch_size`` drawn without replacement, or
        all), after adding those states to the input statistics. Returns ``{"diayn_loss", "diayn_accuracy", "diayn_reward"}`` on the states
        used, before the step (``diayn_reward``: the mean DIAYN reward, scaled). A frozen
        reward makes no step and draws nothing: the same figures on all the states."""
        x = self._states(trajectories)
        if not self.frozen and self.batch_size is not None and self.batch_size < x.shape[0]:
            pick = torch.randperm(x.shape[0], generator=self._gen, device=self.device)
            x = x[pick[:self.batch_size]]
        z = self._skills(x, "trajectories")
        if not self.frozen and self.normalize:
            self.norm.update(take(x, self._index).cpu().numpy())
        with torch.set_grad_enabled(not self.frozen):
            logits = self.discriminator(self._inputs(x))
            loss = F.cross_entropy(logits, z)
        if not bool(torch.isfinite(loss)):
            raise FloatingPointError(f"DIAYN loss is not finite ({float(loss)}); lower lr?")
        stats = {"diayn_loss": float(loss.detach()),
                 "diayn_accuracy": float((logits.detach().argmax(-1) == z).float().mean()),
                 # mean log q(z|s) = -cross-entropy
                 "diayn_reward": self.scale * (-float(loss.detach()) - self.log_p)}
        if not self.frozen:
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            self.n_updates += 1
        return stats

    # ------------------------------------------------------------------ persistence
    def _sizes(self) -> Dict[str, Any]:
        return {"obs_dim": self.obs_dim, "n_skills": self.n_skills, "state": self.state,
                "state_dim": self.state_dim, "hidden": list(self.hidden),
                "normalize": self.normalize}

    def state_dict(self) -> Dict[str, Any]:
        """Discriminator weights, optimiser, minibatch generator, update count, sizes and
        settings (tensors and plain values only). The extra (frozen) reward is not part of
        it: it is rebuilt from its own run."""
        return {"format": FORMAT, **self._sizes(), "lr": self.lr, "scale": self.scale,
                "batch_size": self.batch_size, "seed": self.seed,
                "discriminator": {n: t.detach().cpu().clone()
                                  for n, t in self.discriminator.state_dict().items()},
                "optimizer": self.optimizer.state_dict(),
                "norm": self.norm.state_dict(),
                "generator": self._gen.get_state(),
                "n_updates": self.n_updates}

    def load_state_dict(self, state: Dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`; the sizes must match (ValueError naming what
        differs). This object's lr, scale, batch size and frozen flag are kept."""
        check_saved(state, FORMAT, self._sizes(), "DIAYN reward")
        self.discriminator.load_state_dict(state["discriminator"])
        self.norm.load_state_dict(state["norm"])
        self.optimizer.load_state_dict(state["optimizer"])
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr
        self.n_updates = int(state["n_updates"])
        restore_generator(self._gen, state["generator"], self.seed + self.n_updates)


@dataclass
class DIAYNSettings:
    """Settings of ``--reward diayn`` and ``--reward misc+diayn`` (defaults: see
    :mod:`misc.rewards.diayn`). ``state`` ``None``: the goal side of the run's objective
    (``object_pos`` on Fetch, ``ball_pos`` on PlayGround). ``w_misc``: misc+diayn only,
    the weight of the MISC run's frozen reward. ``seed``/``device`` ``None``: the run's."""

    n_skills: int = 5
    scale: float = 0.5
    state: Optional[str] = None
    hidden: Tuple[int, ...] = (300, 300)
    lr: float = 3e-4
    batch_size: Optional[int] = 128
    normalize: bool = True
    w_misc: float = 0.0
    seed: Optional[int] = None
    device: Optional[str] = None

    def __post_init__(self):
        self.n_skills = _n_skills(self.n_skills)
        self.w_misc = finite_float(self.w_misc, "DIAYN w_misc", 0.0)


def default_state(ctx: BuildContext) -> str:
    """The goal side of the run's objective, or of the env family's default objective
    (``object_pos`` on Fetch, ``ball_pos`` on PlayGround); ValueError when neither exists."""
    from misc.core.presets import default_objective as _default_objective

    spec = ctx.objective or _default_objective(ctx.env_id or "")
    if not spec or ":" not in spec:
        names = [n for n in ctx.layout.names if n != SKILL]
        raise ValueError(f"DIAYN: no default state for {ctx.env_id or 'this env'} (no objective "
                         f"with a goal side); set intrinsic.state to slice names of "
                         f"{', '.join(names)}")
    return spec.split(":", 1)[1]


def build_diayn(ctx: BuildContext, s: DIAYNSettings) -> DIAYNReward:
    device = ctx.device if s.device is None else s.device
    state = s.state if s.state is not None else default_state(ctx)
    extra = None
    if s.w_misc:
        if not ctx.source_run or ctx.load_source_estimator is None:
            raise ValueError("DIAYN w_misc > 0 adds the frozen MISC reward of the run the "
                             "policy comes from: use --reward misc+diayn --policy-from RUN_DIR")
        base = ObsLayout(tuple(f for f in ctx.layout.fields if f[0] != SKILL))
        extra = ctx.load_source_estimator(base, device, "DIAYN w_misc")
    return DIAYNReward(ctx.layout, n_skills=s.n_skills, state=state, hidden=s.hidden, lr=s.lr,
                       scale=s.scale, batch_size=s.batch_size, normalize=s.normalize,
                       extra=extra, w_extra=s.w_misc,
                       seed=ctx.seed if s.seed is None else s.seed, device=device)


def wrap_skills(env, s: DIAYNSettings):
    """The env of a DIAYN run: a skill per episode appended to the state."""
    return SkillWrapper(env, s.n_skills)


SPEC = register_spec(RewardSpec(
    name="diayn", cls=DIAYNReward, settings=DIAYNSettings, build=build_diayn,
    needs=frozenset({"skill"}), wrap_env=wrap_skills,
    summary="DIAYN (Eysenbach et al. 2018): scale * (log q(z|s^g) - log p(z)), a skill z "
            "per episode fed to the policy"))
