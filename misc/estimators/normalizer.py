"""Running mean / std normaliser with the original's std floor.

``x_norm = clip((x - mean) / std, -clip, clip)`` with
``std = sqrt(max(eps**2, E[x^2] - E[x]^2))`` over every vector seen so far (sums kept in
float64). ``eps = 0.01`` is the original's ``norm_eps``: a feature that never changes (a
zeroed goal, a blocked finger) normalises to 0 instead of being blown up to the clip by a
1e-8 epsilon. ``clip = 5`` is the original's ``default_clip_range``.
"""
from __future__ import annotations

from typing import Dict

import numpy as np
import torch


class Normalizer:
    """Normaliser of ``size``-vectors (see the module docstring)."""

    def __init__(self, size: int, eps: float = 0.01, clip: float = 5.0, device="cpu"):
        if int(size) < 0:
            raise ValueError(f"size must be >= 0, got {size}")
        if not float(eps) > 0:
            raise ValueError(f"eps must be positive, got {eps}")
        if not float(clip) > 0:
            raise ValueError(f"clip must be positive, got {clip}")
        self.size, self.eps, self.clip = int(size), float(eps), float(clip)
        self.device = torch.device(device)
        self.sum = np.zeros(self.size, np.float64)
        self.sumsq = np.zeros(self.size, np.float64)
        self.count = 0
        self.mean = np.zeros(self.size, np.float64)
        self.std = np.ones(self.size, np.float64)
        self._sync()

    def update(self, x) -> None:
        """Add the rows of ``x`` (..., size) to the statistics."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.size)
        if not np.isfinite(x).all():
            raise ValueError("Normalizer.update: input contains NaN or inf")
        self.sum += x.sum(axis=0)
        self.sumsq += np.square(x).sum(axis=0)
        self.count += x.shape[0]
        self.mean = self.sum / self.count
        var = self.sumsq / self.count - np.square(self.mean)
        self.std = np.sqrt(np.maximum(self.eps ** 2, var))
        self._sync()

    def _sync(self) -> None:
        self._mean_t = torch.as_tensor(self.mean, dtype=torch.float32, device=self.device)
        self._inv_std_t = torch.as_tensor(1.0 / self.std, dtype=torch.float32, device=self.device)
        self._mean32 = self.mean.astype(np.float32)
        self._inv_std32 = (1.0 / self.std).astype(np.float32)

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """numpy float32 ``clip((x - mean) / std)``."""
        out = (np.asarray(x, dtype=np.float32) - self._mean32) * self._inv_std32
        return np.clip(out, -self.clip, self.clip, out=out)

    def normalize_t(self, x: torch.Tensor) -> torch.Tensor:
        """The same on a float32 tensor of this normaliser's device."""
        return ((x - self._mean_t) * self._inv_std_t).clamp_(-self.clip, self.clip)

    def to(self, device) -> "Normalizer":
        self.device = torch.device(device)
        self._sync()
        return self

    def state_dict(self) -> Dict[str, object]:
        return {"size": self.size, "eps": self.eps, "clip": self.clip, "count": int(self.count),
                "sum": torch.as_tensor(self.sum), "sumsq": torch.as_tensor(self.sumsq)}

    def load_state_dict(self, state: Dict[str, object]) -> None:
        if int(state["size"]) != self.size:
            raise ValueError(f"normaliser of size {state['size']} does not fit size {self.size}")
        self.eps, self.clip = float(state["eps"]), float(state["clip"])
        self.sum = np.asarray(state["sum"], dtype=np.float64).copy()
        self.sumsq = np.asarray(state["sumsq"], dtype=np.float64).copy()
        self.count = int(state["count"])
        if self.count:
            self.mean = self.sum / self.count
            var = self.sumsq / self.count - np.square(self.mean)
            self.std = np.sqrt(np.maximum(self.eps ** 2, var))
        else:
            self.mean = np.zeros(self.size, np.float64)
            self.std = np.ones(self.size, np.float64)
        self._sync()


__all__ = ["Normalizer"]
