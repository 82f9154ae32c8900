"""Bootstrap intervals of a study's scores: seeds, then layouts within a seed.

``scores[arm]`` is an (S, L) array: seed s's score on its l-th layout. Every arm of a seed
is scored on the same L layouts. One bootstrap replicate draws S seeds with replacement,
then L layouts with replacement within each drawn seed, and takes the mean over the drawn
seeds of the mean over the drawn layouts. **Paired** (the default): every arm uses the same
draws, so a difference between two arms keeps the per-layout pairing and only the
disagreement between the arms is resampled. **Unpaired**: each arm draws on its own (what
the interval would be if the arms had been scored on independent layouts and seeds). The
interval is the percentile interval of the replicates; the point estimate is the
statistic on the data as measured.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robopocket_ros.study.errors import StudyError

Scores = Mapping[str, npt.ArrayLike]


@dataclass(frozen=True)
class Interval:
    """A point estimate and its bootstrap interval."""

    mean: float
    low: float
    high: float

    def to_dict(self) -> dict[str, float]:
        """JSON-ready form."""
        return {'mean': round(self.mean, 4), 'low': round(self.low, 4),
                'high': round(self.high, 4)}


def _arrays(scores: Scores) -> dict[str, npt.NDArray[np.float64]]:
    arrays = {arm: np.asarray(v, dtype=np.float64) for arm, v in scores.items()}
    shapes = {a.shape for a in arrays.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2 or 0 in next(iter(shapes)):
        raise StudyError(f'every arm needs the same (seeds, layouts) scores, got '
                         f'{ {arm: a.shape for arm, a in arrays.items()} }')
    return arrays


def _draws(shape: tuple[int, ...], rng: np.random.Generator, reps: int
           ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Indices of ``reps`` replicates: seeds (reps, S, 1), then layouts (reps, S, L)."""
    seeds, layouts = shape
    s = rng.integers(0, seeds, size=(reps, seeds))
    return s[:, :, None], rng.integers(0, layouts, size=(reps, seeds, layouts))


def bootstrap(scores: Scores, differences: Mapping[str, tuple[str, str]], *,
              reps: int = 2000, seed: int = 0, level: float = 0.95, paired: bool = True
              ) -> dict[str, Interval]:
    """Each arm's mean and each named difference ``a - b`` with its ``level`` interval."""
    arrays = _arrays(scores)
    for a, b in differences.values():
        if a not in arrays or b not in arrays:
            raise StudyError(f'cannot compare {a!r} with {b!r}: arms are {list(arrays)}')
    rng = np.random.default_rng(seed)
    shape = next(iter(arrays.values())).shape
    shared = _draws(shape, rng, reps) if paired else None
    draws = {arm: x[shared if shared is not None else _draws(shape, rng, reps)].mean(
        axis=(1, 2))
             for arm, x in arrays.items()}
    tail = (1.0 - level) / 2 * 100
    out: dict[str, Interval] = {}

    def interval(point: float, values: npt.NDArray[np.float64]) -> Interval:
        low, high = np.percentile(values, [tail, 100 - tail])
        return Interval(point, float(low), float(high))

    for arm, x in arrays.items():
        out[arm] = interval(float(x.mean()), draws[arm])
    for name, (a, b) in differences.items():
        out[name] = interval(float(arrays[a].mean() - arrays[b].mean()), draws[a] - draws[b])
    return out
