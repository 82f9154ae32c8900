"""A loaded policy: network + normaliser + version on a device, answering batched queries."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt
import torch

from robopocket_ros.domain.observation import Observation
from robopocket_ros.policy.backends import compile_openvino, resolve_backend
from robopocket_ros.policy.checkpoint import Checkpoint
from robopocket_ros.policy.config import PolicyConfig
from robopocket_ros.policy.errors import CheckpointError, PolicyError
from robopocket_ros.policy.model import Denoiser, DiffusionModel, Encoder
from robopocket_ros.policy.normalizer import Normalizer

Device = Literal['auto', 'cpu', 'cuda']
DEVICES: tuple[Device, ...] = get_args(Device)


def resolve_device(device: str) -> torch.device:
    """``auto`` picks CUDA when available; ``cuda`` without a GPU is an error."""
    if device not in DEVICES:
        raise PolicyError(f'device {device!r} not in {DEVICES}')
    if device == 'auto':
        return torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    if device == 'cuda' and not torch.cuda.is_available():
        raise PolicyError("device 'cuda' asked for but torch sees no CUDA GPU; use 'auto'")
    return torch.device(device)


class DiffusionPolicy:
    """``predict(observations) -> (B, pred_horizon, action_dim)`` raw (unnormalised)
    actions; ``sample(observations, seeds)`` draws K of them per observation in one pass.

    ``backend`` (:mod:`~robopocket_ros.policy.backends`): ``eager`` runs the torch modules
    (the reference), ``openvino`` compiles encoder and U-Net for the CPU here, in the
    constructor (seconds: build it off the query path), ``auto`` is OpenVINO on the CPU and
    eager on CUDA.
    """

    def __init__(self, model: DiffusionModel, normalizer: Normalizer, version: str | None,
                 device: str | torch.device = 'auto', backend: str = 'eager') -> None:
        self.device = device if isinstance(device, torch.device) else resolve_device(device)
        self.backend = resolve_backend(backend, self.device)
        self.model = model.to(self.device).eval()
        self.normalizer = normalizer
        self.version = version
        self._encoder: Encoder | None = None
        self._denoiser: Denoiser | None = None
        if self.backend == 'openvino':
            self._encoder, self._denoiser = compile_openvino(self.model)

    @property
    def config(self) -> PolicyConfig:
        """The model config."""
        return self.model.config

    @classmethod
    def from_checkpoint(cls, checkpoint: Checkpoint, device: str | torch.device = 'auto',
                        backend: str = 'eager') -> DiffusionPolicy:
        """Build the network of a (validated) checkpoint and load its weights."""
        model = DiffusionModel(checkpoint.config, load_pretrained=False)
        try:
            model.load_state_dict(checkpoint.state_dict, strict=True)
        except RuntimeError as exc:
            raise CheckpointError(f'checkpoint weights do not load: {exc}') from exc
        return cls(model, checkpoint.normalizer, checkpoint.version, device, backend)

    def _batch(self, observations: Sequence[Observation]
               ) -> tuple[torch.Tensor | None, torch.Tensor]:
        cfg = self.config
        if not observations:
            raise PolicyError('predict needs at least one observation')
        size = cfg.low_dim_size
        for i, obs in enumerate(observations):
            if obs.low_dim.shape != (size,):
                raise PolicyError(f'observation {i} has low_dim {obs.low_dim.shape}, the '
                                  f'policy takes ({size},) (spec {cfg.observation})')
        low = torch.from_numpy(np.stack([o.low_dim for o in observations]).astype(np.float32))
        image = None
        expected = cfg.observation.image_shape
        if expected is not None:
            for i, obs in enumerate(observations):
                if obs.image is None or obs.image.shape != expected:
                    shape = None if obs.image is None else obs.image.shape
                    raise PolicyError(f'observation {i} has image {shape}, the policy takes '
                                      f'{expected}')
            stacked = np.stack([o.image for o in observations])  # type: ignore[misc]
            image = torch.from_numpy(stacked).permute(0, 3, 1, 2).to(self.device)
        return image, self.normalizer.normalize_low_dim(low.to(self.device))

    def _actions(self, observations: Sequence[Observation], repeat: int = 1,
                 generator: torch.Generator | None = None, noise: torch.Tensor | None = None
                 ) -> npt.NDArray[np.float32]:
        """Raw actions (B·repeat, pred_horizon, A): each observation encoded once, its
        condition repeated ``repeat`` times (rows b·repeat … b·repeat + repeat − 1), DDIM
        over every row in one pass."""
        image, low = self._batch(observations)
        cond = self.model.condition(image, low, self._encoder).repeat_interleave(repeat, dim=0)
        actions = self.normalizer.unnormalize_action(
            self.model.sample(cond, generator, self._denoiser, noise))
        return actions.float().cpu().numpy()

    @torch.inference_mode()
    def predict(self, observations: Sequence[Observation], seed: int | None = None
                ) -> npt.NDArray[np.float32]:
        """Sample one action sequence per observation, all in one batched pass."""
        generator = None
        if seed is not None:
            generator = torch.Generator(device=self.device).manual_seed(seed)
        return self._actions(observations, generator=generator)

    @torch.inference_mode()
    def sample(self, observations: Sequence[Observation], seeds: Sequence[Sequence[int]]
               ) -> npt.NDArray[np.float32]:
        """K action sequences per observation, (B, K, pred_horizon, A), in one batched pass.

        ``seeds`` holds one sequence of K seeds per observation. Each observation is
        encoded once and DDIM runs on all B·K rows together; row (b, k) starts from the
        noise that ``seeds[b][k]`` alone draws, so sample k of observation b equals
        ``predict([observations[b]], seed=seeds[b][k])[0]``.
        """
        rows = [list(row) for row in seeds]
        k = len(rows[0]) if rows else 0
        if len(rows) != len(observations) or k == 0 or any(len(row) != k for row in rows):
            raise PolicyError(f'sample needs one sequence of K >= 1 seeds per observation, '
                              f'the same K for each: got {[len(row) for row in rows]} for '
                              f'{len(observations)} observations')
        shape = (self.config.pred_horizon, self.config.action_dim)
        noise = torch.stack([
            torch.randn(shape, device=self.device,
                        generator=torch.Generator(device=self.device).manual_seed(seed))
            for row in rows for seed in row])
        actions = self._actions(observations, k, noise=noise)
        return actions.reshape(len(rows), k, *shape)
