"""The bare model time: ``DiffusionPolicy.predict`` alone, without nodes or transport."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from robopocket_ros.domain.observation import Observation
from robopocket_ros.policy.config import PolicyConfig
from robopocket_ros.policy.policy import DiffusionPolicy


def probe_observation(config: PolicyConfig) -> Observation:
    """A zero observation of the shape ``config`` takes (the prediction time does not
    depend on the values)."""
    shape = config.observation.image_shape
    return Observation(image=None if shape is None else np.zeros(shape, np.uint8),
                       low_dim=np.zeros(config.low_dim_size, dtype=np.float32))


def predict_times_ms(policy: DiffusionPolicy, observations: Sequence[Observation],
                     samples: int, warmup: int = 3) -> list[float]:
    """Wall time (ms) of ``samples`` predictions of the batch ``observations``, after
    ``warmup`` untimed ones, with the caller's torch thread count."""
    times = []
    for i in range(warmup + samples):
        start = time.perf_counter()
        policy.predict(list(observations))
        if i >= warmup:
            times.append((time.perf_counter() - start) * 1e3)
    return times
