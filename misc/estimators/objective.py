"""Objectives: which named slices of a flat state vector are the controllable state s^c and
which are the goal states s^g_1, s^g_2, ... of a MISC-style intrinsic reward.

Spec syntax (names come from the env's :class:`bullet_envs.layout.ObsLayout`)::

    controllable:goal1+goal2+...

* ``:`` separates the controllable side from the goal side (exactly one ``:``).
* ``+`` separates goal states; each goal state is its own MI term (the rewards are summed).
* ``,`` concatenates several names into one state on either side, e.g.
  ``grip_pos,grip_velp:object_pos``.
* The special name ``action`` (controllable side only) is the action taken at that step
  (needs ``action_dim``). See :meth:`Objective.split_trajectories` for how actions are
  aligned with states.

Examples: ``grip_pos:object_pos``, ``robot_pos:ball_pos+blue_ball_pos``,
``right_wheel:left_wheel``, ``action:ball_pos``.

Index arrays are computed once at parse time; a field list that is one contiguous range
is stored as a ``slice`` so extraction is a view (no copy) on numpy and torch.
"""
from __future__ import annotations

from typing import List, Optional, Sequence, Tuple, Union

import numpy as np

from bullet_envs.layout import ObsLayout

ACTION = "action"

Index = Union[slice, np.ndarray]

#: objectives that make sense where their names exist (the default objectives of the env
#: families); error messages suggest the first one that fits the layout at hand
EXAMPLE_SPECS = ("grip_pos:object_pos", "robot_pos:ball_pos+blue_ball_pos", "robot_pos:ball_pos")


def _spec_names(spec: str) -> List[str]:
    return [n for side in spec.split(":") for g in side.split("+") for n in g.split(",")]


def example_spec(layout: ObsLayout) -> Optional[str]:
    """The first of :data:`EXAMPLE_SPECS` whose names all exist in ``layout`` (None if none
    does: e.g. FetchReach, which has no object, or the wheel states of PlayGroundImage)."""
    for spec in EXAMPLE_SPECS:
        if all(n in layout for n in _spec_names(spec)):
            return spec
    return None


def names_hint(layout: ObsLayout) -> str:
    """What an objective for ``layout`` may name, for error messages: its state names,
    ``action`` (controllable side only) and an example when one of :data:`EXAMPLE_SPECS`
    fits. Never suggests a name the layout does not have."""
    text = (f"valid state names for this layout: {', '.join(layout.names)}, and "
            f"{ACTION!r} (controllable side only)")
    example = example_spec(layout)
    if example is not None:
        text += f"; e.g. {example!r}"
    return text


def _make_index(layout: ObsLayout, names: Sequence[str]) -> Tuple[Index, int]:
    """Indices of the concatenation of ``names`` in ``layout``: a slice when contiguous."""
    idx = layout.indices(list(names)).astype(np.int64)
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx)), len(idx)
    return idx, len(idx)


def _take(x, index: Index, cache: dict):
    """``x[..., index]`` for numpy arrays and torch tensors (index tensors cached per device)."""
    if isinstance(index, slice):
        return x[..., index]
    if isinstance(x, np.ndarray):
        return x[..., index]
    import torch  # local: objective.py stays importable without torch in numpy-only tools

    key = (id(index), x.device)
    t = cache.get(key)
    if t is None:
        t = torch.as_tensor(index, dtype=torch.long, device=x.device)
        cache[key] = t
    return x.index_select(-1, t)


def _cat(parts, like):
    if len(parts) == 1:
        return parts[0]
    if isinstance(like, np.ndarray):
        return np.concatenate(parts, axis=-1)
    import torch

    return torch.cat(parts, dim=-1)


class Objective:
    """A parsed objective bound to an observation layout.

    Attributes:
        controllable: names on the controllable side (may include ``"action"``).
        goals: one tuple of names per goal state.
        layout: the :class:`ObsLayout` the names refer to.
        action_dim: size of the action vector (``None`` when ``action`` is not used).
    """

    def __init__(self, controllable: Sequence[str], goals: Sequence[Sequence[str]],
                 layout: ObsLayout, action_dim: Optional[int] = None):
        self.layout = layout
        self.controllable = tuple(controllable)
        self.goals = tuple(tuple(g) for g in goals)
        self.action_dim = None if action_dim is None else int(action_dim)

        def check(names, side):
            if not names:
                raise ValueError(f"objective: empty {side} state")
            for n in names:
                if n == ACTION and side != "controllable":
                    raise ValueError(
                        f"objective: {ACTION!r} can only be on the controllable side "
                        f"(left of ':'), found it in a goal state")
                if n not in layout and n != ACTION:
                    raise ValueError(
                        f"objective: unknown state name {n!r}; {names_hint(layout)}")
            if len(set(names)) != len(names):
                raise ValueError(f"objective: repeated name in {side} state {list(names)}")

        check(self.controllable, "controllable")
        if not self.goals:
            raise ValueError("objective: no goal state")
        for g in self.goals:
            check(g, "goal")

        def cells(names):
            return {i for n in names if n != ACTION
                    for i in range(layout.slices[n].start, layout.slices[n].stop)}

        mine = cells(self.controllable)
        for g in self.goals:
            if mine & cells(g):
                shared = [n for n in g if cells([n]) & mine]
                raise ValueError(
                    f"objective: {', '.join(map(repr, shared))} is on both sides (controllable "
                    f"{list(self.controllable)} and goal {list(g)}): the MI of a state with "
                    "itself measures no control; put different states on the two sides")

        self.uses_action = ACTION in self.controllable
        if self.uses_action:
            if self.action_dim is None or self.action_dim <= 0:
                raise ValueError(
                    f"objective {self.spec!r} uses {ACTION!r}, so action_dim (a positive "
                    f"int) is required, got {action_dim!r}")
        # Controllable side: ordered segments, each ("obs", index) or ("action", None).
        self._c_segments: List[Tuple[str, Optional[Index]]] = []
        run: List[str] = []
        for n in self.controllable + (None,):
            if n is None or n == ACTION:
                if run:
                    self._c_segments.append(("obs", _make_index(layout, run)[0]))
                    run = []
                if n == ACTION:
                    self._c_segments.append((ACTION, None))
            else:
                run.append(n)
        c_obs = [n for n in self.controllable if n != ACTION]
        self._c_obs_dim = int(sum(layout.slices[n].stop - layout.slices[n].start for n in c_obs))
        self._g_index = [_make_index(layout, g)[0] for g in self.goals]
        self._goal_dims = tuple(_make_index(layout, g)[1] for g in self.goals)
        self._cache: dict = {}

    # ------------------------------------------------------------------ parsing
    @classmethod
    def parse(cls, spec: str, layout: ObsLayout, action_dim: Optional[int] = None) -> "Objective":
        """Parse ``"controllable:goal1+goal2"`` (see module docstring) against ``layout``.

        Raises:
            ValueError: malformed spec (no/more than one ``:``, empty side or name) or an
                unknown name (the message lists the valid names for ``layout``).
        """
        hint = names_hint(layout)
        if not isinstance(spec, str):
            raise ValueError(f"objective spec must be a string 'controllable:goal', got "
                             f"{type(spec).__name__} {spec!r}; {hint}")
        text = spec.replace(" ", "")
        if text.count(":") != 1:
            raise ValueError(
                f"objective spec {spec!r} must have exactly one ':' separating the "
                f"controllable state from the goal states; {hint}")
        left, right = text.split(":")
        if not left:
            raise ValueError(f"objective spec {spec!r}: empty controllable side (left of "
                             f"':'); {hint}")
        if not right:
            raise ValueError(f"objective spec {spec!r}: empty goal side (right of ':'); {hint}")

        def names(part, what):
            out = part.split(",")
            if any(not n for n in out):
                raise ValueError(f"objective spec {spec!r}: empty name in {what} {part!r}; "
                                 f"{hint}")
            return out

        controllable = names(left, "controllable state")
        goal_parts = right.split("+")
        if any(not g for g in goal_parts):
            raise ValueError(f"objective spec {spec!r}: empty goal state between '+'; {hint}")
        goals = [names(g, "goal state") for g in goal_parts]
        return cls(controllable, goals, layout, action_dim)

    # --------------------------------------------------------------- properties
    @property
    def spec(self) -> str:
        """Canonical spec string (no spaces)."""
        return ",".join(self.controllable) + ":" + "+".join(",".join(g) for g in self.goals)

    @property
    def controllable_dim(self) -> int:
        return self._c_obs_dim + (self.action_dim if self.uses_action else 0)

    @property
    def goal_dims(self) -> Tuple[int, ...]:
        return self._goal_dims

    @property
    def n_goals(self) -> int:
        return len(self.goals)

    @property
    def obs_dim(self) -> int:
        return self.layout.size

    def __repr__(self) -> str:
        return f"Objective({self.spec!r}, c_dim={self.controllable_dim}, g_dims={self.goal_dims})"

    # --------------------------------------------------------------- extraction
    def controllable_state(self, obs, actions=None):
        """s^c of ``obs`` (shape ``(..., obs_dim)``) -> ``(..., controllable_dim)``.

        ``actions`` (shape ``(..., action_dim)``, same leading shape) is required when the
        objective uses ``action``. Works on numpy arrays and torch tensors.
        """
        parts = []
        for kind, index in self._c_segments:
            if kind == ACTION:
                if actions is None:
                    raise ValueError(f"objective {self.spec!r} uses 'action': actions are required")
                parts.append(actions)
            else:
                parts.append(_take(obs, index, self._cache))
        return _cat(parts, obs)

    def goal_states(self, obs) -> list:
        """``[s^g_i]``: one ``(..., goal_dims[i])`` array per goal state."""
        return [_take(obs, index, self._cache) for index in self._g_index]

    def split(self, obs, actions=None):
        """``(s_c, [s_g_1, ...])`` of ``obs`` (``(N, obs_dim)`` or ``(B, T, obs_dim)``)."""
        return self.controllable_state(obs, actions), self.goal_states(obs)

    def split_trajectories(self, trajectories, traj_actions=None):
        """States of whole trajectories, aligned for the MI bound.

        Args:
            trajectories: ``(B, T + 1, obs_dim)``.
            traj_actions: ``(B, T, action_dim)``; required when ``uses_action``.

        Returns:
            ``(s_c, [s_g_i])`` with time length ``T + 1`` (all states) for state
            objectives. With ``action`` as controllable state, action ``a_t`` is paired
            with the goal state it produced, ``s^g_{t+1}``, so the time length is ``T``
            (any observation fields on the controllable side are taken from ``s_{t+1}``
            too).
        """
        if not self.uses_action:
            return self.split(trajectories)
        if traj_actions is None:
            raise ValueError(f"objective {self.spec!r} uses 'action': traj_actions are required")
        nxt = trajectories[:, 1:]
        return self.controllable_state(nxt, traj_actions), self.goal_states(nxt)
