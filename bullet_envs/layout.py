"""Named slices of flat observation vectors.

Every env publishes an :class:`ObsLayout` as ``env.unwrapped.obs_layout``: the ordered
names and sizes of the pieces of its state vector (``grip_pos``, ``object_pos``,
``ball_pos``, ``left_wheel`` ...). ``env.unwrapped.obs_key`` names the key of a Dict
observation that the layout indexes (``"observation"`` for Fetch, ``"states"`` for the
PlayGround image env) or is ``None`` when the observation itself is the flat vector.

Later code (objectives of intrinsic rewards, analyses) refers to state by these names
instead of index ranges.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Iterable, Sequence, Tuple

import numpy as np


@dataclass(frozen=True)
class ObsLayout:
    """An ordered list of ``(name, size)`` fields laid end to end in a flat vector."""

    fields: Tuple[Tuple[str, int], ...]
    slices: Dict[str, slice] = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        fields = tuple((str(n), int(s)) for n, s in self.fields)
        object.__setattr__(self, "fields", fields)
        names = [n for n, _ in fields]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate field names in layout: {names}")
        slices, start = {}, 0
        for name, size in fields:
            if size <= 0:
                raise ValueError(f"field {name!r} has non-positive size {size}")
            slices[name] = slice(start, start + size)
            start += size
        object.__setattr__(self, "slices", slices)

    @classmethod
    def from_pairs(cls, pairs: Iterable[Tuple[str, int]]) -> "ObsLayout":
        return cls(tuple(pairs))

    @property
    def names(self) -> Tuple[str, ...]:
        return tuple(n for n, _ in self.fields)

    @property
    def size(self) -> int:
        return sum(s for _, s in self.fields)

    def __contains__(self, name: str) -> bool:
        return name in self.slices

    def slice(self, name: str) -> slice:
        """The slice of ``name``; a KeyError listing the valid names otherwise."""
        try:
            return self.slices[name]
        except KeyError:
            raise KeyError(
                f"unknown state name {name!r}; valid names: {', '.join(self.names)}"
            ) from None

    def indices(self, names: Sequence[str]) -> np.ndarray:
        """Concatenated integer indices of several named fields, in the given order."""
        return np.concatenate([np.arange(self.size)[self.slice(n)] for n in names])

    def get(self, obs, name: str):
        """``obs[..., slice(name)]``; works on numpy arrays and torch tensors."""
        return obs[..., self.slice(name)]

    def split(self, obs) -> Dict[str, np.ndarray]:
        """All fields of ``obs`` (shape ``(..., size)``) as a dict of views."""
        if obs.shape[-1] != self.size:
            raise ValueError(f"expected last dimension {self.size}, got shape {tuple(obs.shape)}")
        return {n: obs[..., s] for n, s in self.slices.items()}
