"""DISCERN: a goal-achievement reward learned by telling the goal from decoys
(Warde-Farley et al. 2018, "Unsupervised control through non-parametric discriminative
rewards").

An embedding ``e(.)`` (an MLP, output L2-normalised) maps a point of the *goal space* to
the unit sphere. A state ``s`` is scored against its episode's goal ``g`` and ``K`` decoy
goals ``d_1 .. d_K`` drawn from previously achieved states::

    q(g | s) = exp(beta e(s).e(g)) / (exp(beta e(s).e(g)) + sum_k exp(beta e(s).e(d_k)))

``e`` sees the slice ``state`` of the flat state (default ``object_pos``: on Fetch the
achieved goal is the object's position) and the goal vector itself; the two must have the
same size (Fetch: 3). :meth:`DiscernReward.update` does one Adam step on the
cross-entropy ``-log q(g | s_T)`` of the final states of a batch of whole episodes, each
with its own goal and ``K`` decoys.

The reward (the form we chose)
------------------------------
``q`` is a probability over the goal and the decoys, so ``log q <= 0`` and the literal
``max(0, log q)`` would be 0 for every state. The clip at 0 only bites with the chance
level ``1 / (K + 1)`` as the baseline, so the reward is::

    r = scale * max(0, log q(g | s) + log(K + 1))        in [0, scale * log(K + 1)]

positive exactly when the embedding puts the goal above chance among the K + 1
candidates, 0 for an embedding that cannot tell them apart, and at its maximum
``log(K + 1)`` when ``q -> 1``. Its batch mean is the InfoNCE lower bound on
``I(S; G)`` (clipped pointwise), the ``I(S^g; G^e)`` term the MISC paper adds to its
``I(S^c; S^g)``.

When (``reward_at``): ``"step"`` (default) scores every transition by the state it
reached, ``s_t+1``; ``"final"`` scores only the last transition of an episode (the
original's sparse form; the trainers pass ``last=`` for it) and gives 0 elsewhere. We
default to ``"step"``: the Fetch task reward (-1/0) and the MISC reward are per-step
terms, so ``r+discern`` and ``misc+discern`` add like to like; the reward interface
scores transitions, and a final-only reward is one transition in T (50 on Fetch) of a
sampled batch, a much sparser signal for DDPG (gamma 0.98); the embedding is a function
of the goal space only, so scoring ``s_t+1`` with the embedding trained on ``s_T`` needs
nothing new.

Goals (our choice, the simplest faithful one for the MISC paper's Fetch tables)
------------------------------------------------------------------------------
The original samples the policy's goals from a buffer of achieved states (and relabels a
fraction of episodes with hindsight goals). Here **the policy pursues the env's own
goals** (``desired_goal``; the modes ``discern``, ``r+discern`` and ``misc+discern`` show
them to the policy) and DISCERN scores the state against that goal. The table rows
(DISCERN, R+DISCERN, R+DISCERN+MISC) are task success on the env's goals, which on
Fetch are themselves object positions, i.e. points of the achieved-goal space; training
on another goal distribution than the one evaluated, or on goals the task reward does not
know (R+DISCERN sums both rewards for one goal), would make those rows measure something
else. Decoys still come from achieved states, as in the original: the final state of
each episode of an update batch is scored against its goal and ``K`` achieved states of
the *other* episodes of the batch (a batch drawn from the replay buffer; an episode drawn
twice can meet itself, with probability about one in the number of stored episodes).
Each update also refills a **decoy bank** of ``decoy_bank`` achieved states drawn from
its batch, from which :meth:`reward` draws its ``K`` decoys per transition. No hindsight
relabelling: the lean engine has none, and the MISC paper's Fetch runs use none; with
``engine: sb3`` and ``her: true`` HER relabels the policy's goals and DISCERN scores the
relabelled ones. A consequence worth knowing: with env goals, the embedding learns only
once final states depend on the goals; a policy that ignores its goal leaves ``q`` at
chance (reward about 0), which is what the paper's low DISCERN rows (Push 7.94%,
PickAndPlace 4.23%) look like, and the task reward (R+DISCERN) or MISC's object control
(R+DISCERN+MISC: 95.15% / 48.91%) supplies the dependence.

Other choices (ours; the spec and the original give no state-vector architecture): the
goal-space inputs are standardised by running mean and std of the achieved states seen in
updates (std floored at 0.01, as the policy's normaliser); two hidden layers of 128 ReLU
units, a 32-d embedding, ``beta = 10`` (a temperature of 0.1 for cosine similarities),
``K = 31`` decoys, Adam at 1e-3, a bank of 1024 decoys. :meth:`reward` draws its decoys
with a generator seeded by the update count, so it is a pure function of the reward's
state and its inputs. Before the first update the bank is empty and the reward is 0.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np
import torch
from torch.nn import functional as F

from bullet_envs.layout import ObsLayout
from misc.rewards.base import IntrinsicReward
from misc.rewards.common import (check_saved, checked, default_chunk, finite_float, mlp,
                                 positive_int, restore_generator, select_state, take, widths)
from misc.rewards.registry import BuildContext, RewardSpec, register_spec

FORMAT = "discern-reward-v1"
REWARD_AT = ("step", "final")
NORM_EPS = 0.01


class DiscernReward(IntrinsicReward):
    """DISCERN reward (module docstring).

    Args:
        layout: the flat state's :class:`ObsLayout` (``env.unwrapped.obs_layout``).
        state: ``'+'``-joined slice names of the achieved goal (default ``object_pos``);
            ``None``: the whole flat state (goals are then whole states).
        n_decoys: K, decoy goals per scored state.
        beta: inverse temperature of the softmax over cosine similarities.
        embed_dim, hidden: embedding size and hidden widths of its MLP.
        lr: Adam learning rate.
        reward_at: ``"step"`` (every transition) or ``"final"`` (last transition only).
        scale: reward scale.
        decoy_bank: achieved states kept (refilled by each update) for :meth:`reward`.
        batch_size: episodes per update: ``None`` all of the batch, an int that many drawn
            without replacement.
        seed: initialisation, decoy and minibatch draws (global RNG untouched).
        device: torch device. chunk_size: rows per network pass in :meth:`reward`.
    """

    #: the trainers pass ``goals=`` (and ``last=``) to reward() and ``goals=`` to update()
    uses_goals = True
    SETTINGS = ("state", "n_decoys", "beta", "embed_dim", "hidden", "lr", "reward_at", "scale",
                "decoy_bank", "batch_size", "seed")

    def __init__(self, layout: ObsLayout, state: Optional[str] = "object_pos",
                 n_decoys: int = 31, beta: float = 10.0, embed_dim: int = 32,
                 hidden: Sequence[int] = (128, 128), lr: float = 1e-3, reward_at: str = "step",
                 scale: float = 1.0, decoy_bank: int = 1024, batch_size: Optional[int] = None,
                 seed: int = 0, device="cpu", chunk_size: Optional[int] = None):
        check_settings(n_decoys=n_decoys, beta=beta, embed_dim=embed_dim, hidden=hidden, lr=lr,
                       reward_at=reward_at, scale=scale, decoy_bank=decoy_bank,
                       batch_size=batch_size, seed=seed)
        self.state_names, self._index, self.state_dim = select_state(layout, state,
                                                                     "DISCERN state")
        self.layout = layout
        self.obs_dim = layout.size
        self.state = None if self.state_names is None else "+".join(self.state_names)
        self.n_decoys = int(n_decoys)
        self.beta = float(beta)
        self.embed_dim = int(embed_dim)
        self.hidden = widths(hidden, "DISCERN hidden")
        self.lr = float(lr)
        self.reward_at = reward_at
        self.scale = float(scale)
        self.decoy_bank = int(decoy_bank)
        self.batch_size = None if batch_size is None else int(batch_size)
        self.seed = int(seed)
        self.device = torch.device(device)
        self.chunk_size = default_chunk(self.device, chunk_size)
        if isinstance(self._index, torch.Tensor):
            self._index = self._index.to(self.device)
        self.frozen = False
        self.n_updates = 0

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.net = mlp((self.state_dim, *self.hidden, self.embed_dim)).to(self.device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=self.lr)
        self._gen = torch.Generator(device=self.device)
        self._gen.manual_seed(self.seed)
        G = self.state_dim
        self.bank = torch.zeros((0, G), dtype=torch.float32, device=self.device)
        # running statistics of the achieved states (goal space), float64
        self._count = torch.zeros((), dtype=torch.float64, device=self.device)
        self._mean = torch.zeros(G, dtype=torch.float64, device=self.device)
        self._m2 = torch.zeros(G, dtype=torch.float64, device=self.device)

    def settings(self) -> Dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v)
                for k, v in ((k, getattr(self, k)) for k in self.SETTINGS)}

    @property
    def reward_range(self) -> Tuple[float, float]:
        return 0.0, self.scale * math.log(self.n_decoys + 1)

    @property
    def chance_log_q(self) -> float:
        """``log q`` of an embedding that cannot tell the candidates apart: -log(K + 1)."""
        return -math.log(self.n_decoys + 1)

    # ------------------------------------------------------------------ the embedding
    def _norm_stats(self) -> Tuple[torch.Tensor, torch.Tensor]:
        if float(self._count) <= 0:
            return (torch.zeros(self.state_dim, device=self.device),
                    torch.ones(self.state_dim, device=self.device))
        std = (self._m2 / self._count).sqrt().clamp_min(NORM_EPS)
        return self._mean.float(), std.float()

    def _embed_t(self, x: torch.Tensor, stats=None) -> torch.Tensor:
        mean, std = self._norm_stats() if stats is None else stats
        return F.normalize(self.net((x - mean) / std), dim=-1)

    def embed(self, x) -> np.ndarray:
        """L2-normalised embeddings ``(N, embed_dim)`` of goal-space points ``(N, G)``."""
        t = checked(x, "x", 2, self.state_dim, self.device)
        with torch.inference_mode():
            return self._embed_t(t).cpu().numpy()

    def _log_q_t(self, s: torch.Tensor, g: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        """``log_softmax`` over ``[goal, decoys]`` (N, K+1) of embeddings ``s`` (N, E),
        ``g`` (N, E) and ``d`` (N, K, E); column 0 is the goal."""
        pos = (s * g).sum(-1, keepdim=True)
        neg = torch.einsum("ne,nke->nk", s, d)
        return (self.beta * torch.cat([pos, neg], dim=1)).log_softmax(dim=1)

    def _reward_of(self, log_q: torch.Tensor) -> torch.Tensor:
        return (log_q + math.log(self.n_decoys + 1)).clamp_min(0.0) * self.scale

    # ------------------------------------------------------------------ inputs
    def _goals(self, goals, n: int) -> torch.Tensor:
        if goals is None:
            raise ValueError("DISCERN needs the goal of each transition (goals=None): train "
                             "it on a goal-conditioned env (a Dict observation with "
                             "desired_goal) whose goals the policy sees (no zero_goals)")
        g = checked(goals, "goals", 2, self.state_dim, self.device)
        if g.shape[0] != n:
            raise ValueError(f"goals has {g.shape[0]} rows for {n} transitions")
        return g

    def _episode_goals(self, goals, b: int, t: int) -> torch.Tensor:
        """The goal of each of ``b`` episodes: ``goals`` (B, T, G) per step (the last
        step's is the episode's) or (B, G)."""
        if goals is None:
            raise ValueError("DISCERN needs the goals of the trajectories (goals=None), "
                             "shape (B, T, G) or (B, G)")
        ndim = np.ndim(goals) if not isinstance(goals, torch.Tensor) else goals.dim()
        g = checked(goals, "goals", 3 if ndim == 3 else 2, self.state_dim, self.device)
        if g.dim() == 3:
            if g.shape[:2] != (b, t):
                raise ValueError(f"goals must be (B, T, {self.state_dim}) = ({b}, {t}, "
                                 f"{self.state_dim}) for these trajectories, got {tuple(g.shape)}")
            g = g[:, -1]
        elif g.shape[0] != b:
            raise ValueError(f"goals has {g.shape[0]} rows for {b} trajectories")
        return g

    def _last(self, last, n: int) -> torch.Tensor:
        if last is None:
            raise ValueError("DISCERN with reward_at='final' needs last= (whether each "
                             "transition ends its episode)")
        m = torch.as_tensor(np.asarray(last), device=self.device).reshape(-1)
        if m.shape[0] != n:
            raise ValueError(f"last has {m.shape[0]} entries for {n} transitions")
        return m.to(torch.bool)

    # ------------------------------------------------------------------ reward
    def _reward_generator(self) -> torch.Generator:
        gen = torch.Generator(device=self.device)
        gen.manual_seed((self.seed * 1_000_003 + self.n_updates) % (2 ** 63))
        return gen

    def _log_q_transitions(self, next_obs, goals) -> Optional[torch.Tensor]:
        o1 = checked(next_obs, "next_obs", 2, self.obs_dim, self.device)
        g = self._goals(goals, o1.shape[0])
        m = self.bank.shape[0]
        if m == 0:
            return None
        gen = self._reward_generator()
        out = torch.empty(o1.shape[0], dtype=torch.float32, device=self.device)
        with torch.inference_mode():
            stats = self._norm_stats()
            bank = self._embed_t(self.bank, stats)
            for start in range(0, o1.shape[0], self.chunk_size):
                sl = slice(start, start + self.chunk_size)
                s = self._embed_t(take(o1[sl], self._index), stats)
                ge = self._embed_t(g[sl], stats)
                di = torch.randint(0, m, (s.shape[0], self.n_decoys), generator=gen,
                                   device=self.device)
                out[sl] = self._log_q_t(s, ge, bank[di])[:, 0]
        return out

    def log_q(self, next_obs, goals) -> np.ndarray:
        """``log q(g | s)`` (N,) of the reached states ``next_obs`` against ``goals`` and
        decoys from the bank (the ones :meth:`reward` uses); NaN before the first update."""
        lq = self._log_q_transitions(next_obs, goals)
        if lq is None:
            return np.full(np.shape(next_obs)[0], np.nan, np.float32)
        return lq.cpu().numpy()

    def reward(self, obs, next_obs, actions=None, goals=None, last=None) -> np.ndarray:
        """``scale * max(0, log q(g | s_t+1) + log(K + 1))``, shape (N,), float32 (only
        where ``last`` with ``reward_at='final'``); 0 before the first update. No
        gradient, no change of state."""
        o = checked(obs, "obs", 2, self.obs_dim, self.device)
        o1 = checked(next_obs, "next_obs", 2, self.obs_dim, self.device)
        if o.shape[0] != o1.shape[0]:
            raise ValueError(f"obs and next_obs have different lengths: {o.shape[0]}, "
                             f"{o1.shape[0]}")
        mask = self._last(last, o.shape[0]) if self.reward_at == "final" else None
        lq = self._log_q_transitions(o1, goals)
        if lq is None:
            return np.zeros(o.shape[0], np.float32)
        r = self._reward_of(lq)
        if mask is not None:
            r = torch.where(mask, r, torch.zeros_like(r))
        return r.cpu().numpy().astype(np.float32, copy=False)

    # ------------------------------------------------------------------ update
    def _decoy_draw(self, rows: torch.Tensor, b: int, t1: int, gen: torch.Generator
                    ) -> Tuple[torch.Tensor, torch.Tensor]:
        """``(episodes (len(rows), K), times (b,))``: each of the ``rows`` gets K other
        episodes of the batch, uniformly; each episode of the batch one time, uniformly."""
        n = rows.shape[0]
        shift = torch.randint(1, b, (n, self.n_decoys), generator=gen, device=self.device)
        ep = (rows.reshape(-1, 1) + shift) % b
        t = torch.randint(0, t1, (b,), generator=gen, device=self.device)
        return ep, t

    def decoy_indices(self, rows: torch.Tensor, b: int, t1: int, gen: torch.Generator
                      ) -> Tuple[torch.Tensor, torch.Tensor]:
        """``(episode, time)`` indices (len(rows), K) of the training decoys of the
        episodes ``rows`` of a batch of ``b`` episodes of ``t1`` states: achieved states of
        the other episodes, the episode uniform, the time uniform (one time per episode and
        update, so that each decoy state is embedded once per update)."""
        ep, t = self._decoy_draw(rows, b, t1, gen)
        return ep, t[ep]

    def _losses(self, ach: torch.Tensor, g: torch.Tensor, rows: torch.Tensor,
                gen: torch.Generator):
        b, t1, _ = ach.shape
        ep, t = self._decoy_draw(rows, b, t1, gen)
        stats = self._norm_stats()
        s = self._embed_t(ach[rows, -1], stats)
        ge = self._embed_t(g[rows], stats)
        d = self._embed_t(ach[torch.arange(b, device=self.device), t], stats)[ep]
        lq = self._log_q_t(s, ge, d)
        loss = -lq[:, 0].mean()
        acc = (lq.argmax(dim=1) == 0).float().mean()
        return loss, lq[:, 0].detach(), acc.detach()

    def _stats(self, loss, lq, acc) -> Dict[str, float]:
        return {"discern_loss": float(loss.detach()), "discern_accuracy": float(acc),
                "discern_log_q": float(lq.mean()),
                "discern_reward": float(self._reward_of(lq).mean())}

    def _update_norm(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.state_dim).double()
        n = float(x.shape[0])
        mean = x.mean(0)
        m2 = ((x - mean) ** 2).sum(0)
        tot = self._count + n
        delta = mean - self._mean
        self._mean = self._mean + delta * (n / tot)
        self._m2 = self._m2 + m2 + delta ** 2 * (self._count * n / tot)
        self._count = tot

    def update(self, trajectories, traj_actions=None, goals=None) -> Dict[str, float]:
        """One Adam step on ``-log q(g | s_T)`` over the episodes of ``trajectories``
        ``(B, T+1, obs_dim)`` (all, or ``batch_size`` drawn without replacement) with
        ``goals`` ``(B, T, G)`` (or ``(B, G)``), decoys from the other episodes; then the
        input statistics and the decoy bank are refreshed from the batch's achieved states.

        Returns ``{"discern_loss", "discern_accuracy", "discern_log_q", "discern_reward"}``
        on the episodes used, before the step. A frozen DISCERN makes no step and changes
        nothing (its figures use decoys from a fixed-seed generator)."""
        tr = checked(trajectories, "trajectories", 3, self.obs_dim, self.device)
        b, t1 = tr.shape[0], tr.shape[1]
        if t1 < 2:
            raise ValueError(f"trajectories must be (B, T+1, {self.obs_dim}) with T >= 1, got "
                             f"{tuple(tr.shape)}")
        if b < 2:
            raise ValueError("DISCERN needs at least 2 episodes per update (the decoys of an "
                             f"episode are achieved states of the others), got {b}")
        g = self._episode_goals(goals, b, t1 - 1)
        ach = take(tr, self._index)
        if self.frozen:
            gen = torch.Generator(device=self.device)
            gen.manual_seed(self.seed)
            with torch.no_grad():
                return self._stats(*self._losses(ach, g, torch.arange(b, device=self.device),
                                                 gen))
        self._update_norm(ach)
        rows = torch.arange(b, device=self.device)
        if self.batch_size is not None and self.batch_size < b:
            rows = torch.randperm(b, generator=self._gen, device=self.device)[:self.batch_size]
        loss, lq, acc = self._losses(ach, g, rows, self._gen)
        if not bool(torch.isfinite(loss)):
            raise FloatingPointError(f"DISCERN loss is not finite ({float(loss)}); lower lr?")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        pool = ach.reshape(-1, self.state_dim)
        pick = torch.randint(0, pool.shape[0], (self.decoy_bank,), generator=self._gen,
                             device=self.device)
        self.bank = pool[pick].detach().clone()
        self.n_updates += 1
        return self._stats(loss, lq, acc)

    # ------------------------------------------------------------------ persistence
    def _sizes(self) -> Dict[str, Any]:
        return {"obs_dim": self.obs_dim, "state": self.state, "state_dim": self.state_dim,
                "embed_dim": self.embed_dim, "hidden": list(self.hidden)}

    def state_dict(self) -> Dict[str, Any]:
        """Weights, optimiser, generator, update count, decoy bank, input statistics,
        sizes and settings (tensors and plain values only)."""
        return {"format": FORMAT, **self._sizes(),
                "n_decoys": self.n_decoys, "beta": self.beta, "lr": self.lr,
                "reward_at": self.reward_at, "scale": self.scale,
                "decoy_bank": self.decoy_bank, "batch_size": self.batch_size, "seed": self.seed,
                "net": {n: t.detach().cpu().clone() for n, t in self.net.state_dict().items()},
                "optimizer": self.optimizer.state_dict(),
                "generator": self._gen.get_state(),
                "n_updates": self.n_updates,
                "bank": self.bank.detach().cpu().clone(),
                "norm": {"count": self._count.cpu().clone(), "mean": self._mean.cpu().clone(),
                         "m2": self._m2.cpu().clone()}}

    def load_state_dict(self, state: Dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`; the sizes must match (ValueError naming what
        differs). This object's settings (K, beta, lr, reward_at, scale, bank size, batch
        size) and frozen flag are kept."""
        check_saved(state, FORMAT, self._sizes(), "DISCERN reward")
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr
        self.n_updates = int(state["n_updates"])
        bank = torch.as_tensor(state["bank"], dtype=torch.float32)
        if bank.dim() != 2 or bank.shape[1] != self.state_dim:
            raise ValueError(f"saved DISCERN decoy bank has shape {tuple(bank.shape)}, expected "
                             f"(M, {self.state_dim})")
        self.bank = bank.to(self.device)
        norm = state["norm"]
        self._count = torch.as_tensor(norm["count"], dtype=torch.float64).to(self.device)
        self._mean = torch.as_tensor(norm["mean"], dtype=torch.float64).to(self.device)
        self._m2 = torch.as_tensor(norm["m2"], dtype=torch.float64).to(self.device)
        restore_generator(self._gen, state["generator"], self.seed + self.n_updates)


def check_settings(**s) -> None:
    """ValueError naming the first bad DISCERN setting among those given."""
    if "n_decoys" in s:
        positive_int(s["n_decoys"], "DISCERN n_decoys (K)")
    if "beta" in s:
        finite_float(s["beta"], "DISCERN beta", 0.0, low_open=True)
    if "embed_dim" in s:
        positive_int(s["embed_dim"], "DISCERN embed_dim")
    if "hidden" in s:
        widths(s["hidden"], "DISCERN hidden")
    if "lr" in s:
        finite_float(s["lr"], "DISCERN lr", 0.0, low_open=True)
    if "reward_at" in s and s["reward_at"] not in REWARD_AT:
        raise ValueError(f"DISCERN reward_at must be one of {', '.join(REWARD_AT)}, got "
                         f"{s['reward_at']!r}")
    if "scale" in s:
        finite_float(s["scale"], "DISCERN scale", 0.0)
    if "decoy_bank" in s:
        positive_int(s["decoy_bank"], "DISCERN decoy_bank")
    if s.get("batch_size") is not None:
        positive_int(s["batch_size"], "DISCERN batch_size")
    if s.get("seed") is not None and (isinstance(s["seed"], bool)
                                      or not isinstance(s["seed"], (int, np.integer))):
        raise ValueError(f"DISCERN seed must be an int, got {s['seed']!r}")


@dataclass
class DiscernSettings:
    """Settings of ``--reward discern`` / ``r+discern`` (see :mod:`misc.rewards.discern`;
    the defaults are ours, the original gives none for state vectors). ``seed``/``device``
    ``None``: the run's. Checked when made (a config is refused before training)."""

    state: Optional[str] = "object_pos"
    n_decoys: int = 31
    beta: float = 10.0
    embed_dim: int = 32
    hidden: Tuple[int, ...] = (128, 128)
    lr: float = 1e-3
    reward_at: str = "step"
    scale: float = 1.0
    decoy_bank: int = 1024
    batch_size: Optional[int] = None
    seed: Optional[int] = None
    device: Optional[str] = None

    def __post_init__(self):
        check_settings(**{f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                          if f.name not in ("state", "device")})
        if self.state is not None and not isinstance(self.state, str):
            raise ValueError(f"DISCERN state must be '+'-joined state names or null, got "
                             f"{self.state!r}")


def goal_problem(name: str, ctx: BuildContext, state_dim: int, state: Optional[str]) -> Optional[str]:
    """Why the env of ``ctx`` cannot give DISCERN its goals, or None."""
    if ctx.goal_dim is not None and ctx.goal_dim != state_dim:
        return (f"intrinsic reward {name!r}: the goals of {ctx.env_id or 'this env'} have "
                f"{ctx.goal_dim} numbers but the DISCERN state {state or 'the whole state'!r} "
                f"has {state_dim}; set state to the achieved-goal slice")
    return None


def build_discern(ctx: BuildContext, s: DiscernSettings, name: str = "discern") -> DiscernReward:
    if ctx.layout is None:
        raise ValueError(f"intrinsic reward {name!r} needs an env with a flat state layout "
                         f"(obs_layout); {ctx.env_id or 'this env'} has none")
    r = DiscernReward(ctx.layout, state=s.state, n_decoys=s.n_decoys, beta=s.beta,
                      embed_dim=s.embed_dim, hidden=s.hidden, lr=s.lr, reward_at=s.reward_at,
                      scale=s.scale, decoy_bank=s.decoy_bank, batch_size=s.batch_size,
                      seed=ctx.seed if s.seed is None else s.seed,
                      device=ctx.device if s.device is None else s.device)
    why = goal_problem(name, ctx, r.state_dim, r.state)
    if why:
        raise ValueError(why)
    return r


SPEC = register_spec(RewardSpec(
    name="discern", cls=DiscernReward, settings=DiscernSettings, build=build_discern,
    needs=frozenset({"goal"}),
    summary="DISCERN (Warde-Farley et al. 2018): max(0, log q(goal | state) + log(K+1)), "
            "q a softmax over the goal and K achieved-state decoys of an embedding's cosine "
            "similarities; the policy sees the env's goals"))


__all__ = ["DiscernReward", "DiscernSettings", "build_discern", "SPEC", "check_settings"]
