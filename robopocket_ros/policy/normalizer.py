"""Normaliser: actions min-max to [-1, 1], low-dim observations to zero mean, unit std."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import torch

from robopocket_ros.policy.errors import NormalizerError

RANGE_EPS = 1e-4
"""A dimension whose range (or std) is below this is constant: it maps to 0, not to noise."""

FloatArray = npt.NDArray[np.float32]


class StatsLike(Protocol):
    """What :meth:`Normalizer.from_stats` reads (the dataset's ``SampleStats``)."""

    @property
    def low_dim_mean(self) -> Any: ...
    @property
    def low_dim_std(self) -> Any: ...
    @property
    def action_min(self) -> Any: ...
    @property
    def action_max(self) -> Any: ...


def _vec(name: str, value: Any, size: int | None = None) -> FloatArray:
    arr = np.asarray(value, dtype=np.float32).reshape(-1)
    if size is not None and arr.shape != (size,):
        raise NormalizerError(f'{name} must have {size} values, got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise NormalizerError(f'{name} has non-finite values')
    return arr


@dataclass(frozen=True)
class Normalizer:
    """``norm = raw · scale + offset`` for actions; ``(raw - mean) / std`` for low-dim."""

    action_scale: FloatArray
    action_offset: FloatArray
    low_dim_mean: FloatArray
    low_dim_std: FloatArray

    def __post_init__(self) -> None:
        a = _vec('action_scale', self.action_scale)
        object.__setattr__(self, 'action_scale', a)
        object.__setattr__(self, 'action_offset', _vec('action_offset', self.action_offset,
                                                       a.size))
        m = _vec('low_dim_mean', self.low_dim_mean)
        object.__setattr__(self, 'low_dim_mean', m)
        s = _vec('low_dim_std', self.low_dim_std, m.size)
        if np.any(s <= 0):
            raise NormalizerError('low_dim_std must be positive')
        object.__setattr__(self, 'low_dim_std', s)

    @classmethod
    def fit(cls, action_min: npt.ArrayLike, action_max: npt.ArrayLike,
            low_dim_mean: npt.ArrayLike, low_dim_std: npt.ArrayLike) -> Normalizer:
        """From per-dimension action range and low-dim mean / std."""
        lo = _vec('action_min', action_min)
        hi = _vec('action_max', action_max, lo.size)
        if np.any(hi < lo):
            raise NormalizerError('action_max is below action_min somewhere')
        span = hi - lo
        constant = span < RANGE_EPS
        scale = np.where(constant, 1.0, 2.0 / np.where(constant, 1.0, span))
        offset = np.where(constant, -lo, -1.0 - lo * scale)
        std = _vec('low_dim_std', low_dim_std)
        std = np.where(std < RANGE_EPS, 1.0, std)
        return cls(scale.astype(np.float32), offset.astype(np.float32),
                   _vec('low_dim_mean', low_dim_mean, std.size), std.astype(np.float32))

    @classmethod
    def from_stats(cls, stats: StatsLike) -> Normalizer:
        """From the dataset's SampleStats."""
        return cls.fit(stats.action_min, stats.action_max, stats.low_dim_mean,
                       stats.low_dim_std)

    @classmethod
    def from_arrays(cls, actions: npt.ArrayLike, low_dim: npt.ArrayLike) -> Normalizer:
        """From raw samples: actions (..., A), low-dim (N, D)."""
        a = np.asarray(actions, dtype=np.float64)
        a = a.reshape(-1, a.shape[-1])
        x = np.asarray(low_dim, dtype=np.float64).reshape(len(np.asarray(low_dim)), -1)
        return cls.fit(a.min(0), a.max(0), x.mean(0) if x.size else np.zeros(x.shape[1]),
                       x.std(0) if x.size else np.ones(x.shape[1]))

    @property
    def action_dim(self) -> int:
        """Number of action values per step."""
        return int(self.action_scale.size)

    @property
    def low_dim_size(self) -> int:
        """Length of the low-dim vector."""
        return int(self.low_dim_mean.size)

    def _t(self, arr: FloatArray, like: torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(arr, device=like.device, dtype=like.dtype)

    def normalize_action(self, action: torch.Tensor) -> torch.Tensor:
        """Raw actions (..., A) → [-1, 1]."""
        return action * self._t(self.action_scale, action) + self._t(self.action_offset, action)

    def unnormalize_action(self, action: torch.Tensor) -> torch.Tensor:
        """[-1, 1] → raw actions (..., A)."""
        return (action - self._t(self.action_offset, action)) / self._t(self.action_scale, action)

    def normalize_low_dim(self, low_dim: torch.Tensor) -> torch.Tensor:
        """Raw low-dim (..., D) → standardised."""
        return (low_dim - self._t(self.low_dim_mean, low_dim)) / self._t(self.low_dim_std,
                                                                          low_dim)

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-able statistics."""
        return {k: getattr(self, k).tolist() for k in
                ('action_scale', 'action_offset', 'low_dim_mean', 'low_dim_std')}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Normalizer:
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(*(np.asarray(data[k], dtype=np.float32) for k in
                         ('action_scale', 'action_offset', 'low_dim_mean', 'low_dim_std')))
        except KeyError as exc:
            raise NormalizerError(f'normaliser statistics lack {exc}') from exc
