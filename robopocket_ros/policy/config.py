"""Model configuration of a diffusion policy: what it observes and how big it is.

A :class:`PolicyConfig` travels inside every checkpoint (as a plain dict), so a checkpoint
rebuilds its own network without any other file.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal, get_args

from robopocket_ros.domain.actions import ACTION_DIM
from robopocket_ros.domain.errors import ObservationError
from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.policy.errors import PolicyConfigError

PredictionType = Literal['epsilon', 'sample']
EncoderKind = Literal['resnet', 'timm', 'open_clip']
BetaSchedule = Literal['squaredcos_cap_v2', 'linear']
PREDICTION_TYPES: tuple[PredictionType, ...] = get_args(PredictionType)
ENCODER_KINDS: tuple[EncoderKind, ...] = get_args(EncoderKind)
BETA_SCHEDULES: tuple[BetaSchedule, ...] = get_args(BetaSchedule)


@dataclass(frozen=True)
class EncoderConfig:
    """The image encoder.

    ``resnet`` is our ResNet-style CNN (GroupNorm, channels_last) trained from scratch;
    ``widths``/``blocks`` set its stages (ResNet-18 is (64, 128, 256, 512) × (2, 2, 2, 2)).
    ``timm``/``open_clip`` build the backbone ``name`` from that library (imported only
    then) and load its weights from ``pretrained_path``, a local file: nothing downloads.
    ``pretrained_path`` also works for ``resnet`` (a state_dict of this encoder class).
    """

    kind: EncoderKind = 'resnet'
    widths: tuple[int, ...] = (64, 128, 256, 512)
    blocks: tuple[int, ...] = (2, 2, 2, 2)
    groups: int = 8
    name: str = ''
    pretrained_path: str = ''
    feature_dim: int = 0
    """Output features of a timm / open_clip backbone (0: ask the model)."""


@dataclass(frozen=True)
class PolicyConfig:
    """Everything that fixes a policy's network, its inputs and its diffusion process.

    Defaults follow the RoboPocket paper / UMI (docs/design.md) except ``down_dims``:
    (64, 128, 256) instead of (256, 512, 1024), whose 11× larger U-Net would make a 16-step
    DDIM query on a CPU several times too slow for foresight (docs/policy.md).
    """

    observation: ObservationSpec = field(default_factory=ObservationSpec)
    extras_dims: Mapping[str, int] = field(default_factory=dict)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    down_dims: tuple[int, ...] = (64, 128, 256)
    low_dim_mlp: tuple[int, ...] = ()
    """Hidden widths of an MLP (Linear + Mish each) the normalised low-dim vector passes
    before it conditions the U-Net; () feeds it as it is (Diffusion Policy's low-dim
    default)."""
    kernel_size: int = 5
    step_embed_dim: int = 128
    n_groups: int = 8
    pred_horizon: int = 16
    exec_horizon: int = 8
    action_dt: float = 0.1
    train_steps: int = 50
    inference_steps: int = 16
    beta_schedule: BetaSchedule = 'squaredcos_cap_v2'
    prediction_type: PredictionType = 'epsilon'
    clip_sample: bool = True
    action_dim: int = ACTION_DIM

    def __post_init__(self) -> None:
        object.__setattr__(self, 'extras_dims', {k: int(v) for k, v in self.extras_dims.items()})
        if self.prediction_type not in PREDICTION_TYPES:
            raise PolicyConfigError(
                f'prediction_type {self.prediction_type!r} not in {PREDICTION_TYPES}')
        if self.beta_schedule not in BETA_SCHEDULES:
            raise PolicyConfigError(
                f'beta_schedule {self.beta_schedule!r} not in {BETA_SCHEDULES}')
        if self.encoder.kind not in ENCODER_KINDS:
            raise PolicyConfigError(f'encoder kind {self.encoder.kind!r} not in {ENCODER_KINDS}')
        if not self.down_dims or any(d <= 0 or d % self.n_groups for d in self.down_dims):
            raise PolicyConfigError(
                f'down_dims {self.down_dims} must be positive multiples of n_groups '
                f'{self.n_groups}')
        if any(w < 1 for w in self.low_dim_mlp):
            raise PolicyConfigError(f'low_dim_mlp widths must be positive, got '
                                    f'{self.low_dim_mlp}')
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise PolicyConfigError(
                f'kernel_size must be odd and positive, got {self.kernel_size}')
        if self.pred_horizon % (2 ** (len(self.down_dims) - 1)):
            raise PolicyConfigError(
                f'pred_horizon {self.pred_horizon} must be divisible by '
                f'2^(len(down_dims)-1) = {2 ** (len(self.down_dims) - 1)}')
        if not 1 <= self.exec_horizon <= self.pred_horizon:
            raise PolicyConfigError(
                f'exec_horizon {self.exec_horizon} must be in 1..pred_horizon')
        if not 1 <= self.inference_steps <= self.train_steps:
            raise PolicyConfigError(
                f'inference_steps {self.inference_steps} must be in 1..train_steps '
                f'{self.train_steps}')
        if self.action_dt <= 0:
            raise PolicyConfigError(f'action_dt must be positive, got {self.action_dt}')
        if self.encoder.kind == 'resnet' and self.observation.image_size is not None:
            enc = self.encoder
            if not enc.widths or len(enc.widths) != len(enc.blocks):
                raise PolicyConfigError(
                    f'encoder widths {enc.widths} and blocks {enc.blocks} must have one '
                    'entry per stage')
            if any(w % enc.groups for w in enc.widths):
                raise PolicyConfigError(
                    f'encoder widths {enc.widths} must be multiples of groups {enc.groups}')
        arms = self.observation.arms
        if arms and self.action_dim != ACTION_DIM * len(arms):
            raise PolicyConfigError(
                f'a policy of arms {list(arms)} acts with {ACTION_DIM * len(arms)} values per '
                f'step ({ACTION_DIM} per arm): set action_dim {ACTION_DIM * len(arms)}, not '
                f'{self.action_dim}')
        try:
            self.observation.low_dim_size(self.extras_dims)
        except ObservationError as exc:
            raise PolicyConfigError(
                f'{exc}: give extras_dims a length for every extras name') from exc

    @property
    def low_dim_size(self) -> int:
        """Length of the low-dimensional observation vector."""
        return self.observation.low_dim_size(self.extras_dims)

    def with_(self, **changes: Any) -> PolicyConfig:
        """A copy with some fields changed."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (lists for tuples)."""
        data = asdict(self)
        data['extras_dims'] = dict(self.extras_dims)
        return _listify(data)  # type: ignore[no-any-return]

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PolicyConfig:
        """Rebuild from :meth:`to_dict` output (or a YAML mapping with a subset of keys)."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise PolicyConfigError(f'unknown policy config keys {sorted(unknown)}; '
                                    f'known: {sorted(known)}')
        kwargs: dict[str, Any] = dict(data)
        if 'observation' in kwargs:
            kwargs['observation'] = _observation_from_dict(kwargs['observation'])
        if 'encoder' in kwargs:
            kwargs['encoder'] = _encoder_from_dict(kwargs['encoder'])
        for key in ('down_dims', 'low_dim_mlp'):
            if key in kwargs:
                kwargs[key] = tuple(int(d) for d in kwargs[key])
        try:
            return cls(**kwargs)
        except TypeError as exc:
            raise PolicyConfigError(f'bad policy config: {exc}') from exc


def _listify(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _listify(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_listify(v) for v in value]
    return value


def _observation_from_dict(data: Any) -> ObservationSpec:
    if isinstance(data, ObservationSpec):
        return data
    known = {f.name for f in fields(ObservationSpec)}
    if not isinstance(data, Mapping) or set(data) - known:
        raise PolicyConfigError(f'observation must be a mapping with keys from {sorted(known)}')
    kwargs = dict(data)
    for key in ('extras', 'arms'):
        if key in kwargs:
            kwargs[key] = tuple(str(e) for e in kwargs[key])
    try:
        return ObservationSpec(**kwargs)
    except ObservationError as exc:
        raise PolicyConfigError(str(exc)) from exc


def _encoder_from_dict(data: Any) -> EncoderConfig:
    if isinstance(data, EncoderConfig):
        return data
    known = {f.name for f in fields(EncoderConfig)}
    if not isinstance(data, Mapping) or set(data) - known:
        raise PolicyConfigError(f'encoder must be a mapping with keys from {sorted(known)}')
    kwargs = dict(data)
    for key in ('widths', 'blocks'):
        if key in kwargs:
            kwargs[key] = tuple(int(v) for v in kwargs[key])
    return EncoderConfig(**kwargs)
