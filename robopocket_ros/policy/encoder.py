"""Image encoders: our ResNet-style CNN, or a timm / open_clip backbone from local weights.

Every encoder takes uint8 images (B, 3, H, W) and returns features (B, ``out_dim``); it
normalises the pixels itself, so callers never think about mean and std.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import torch
from torch import nn

from robopocket_ros.policy.config import EncoderConfig
from robopocket_ros.policy.errors import EncoderError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


class BasicBlock(nn.Module):
    """ResNet basic block with GroupNorm (BatchNorm misbehaves with EMA and small batches)."""

    def __init__(self, dim_in: int, dim_out: int, stride: int, groups: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(dim_in, dim_out, 3, stride, 1, bias=False)
        self.norm1 = nn.GroupNorm(groups, dim_out)
        self.conv2 = nn.Conv2d(dim_out, dim_out, 3, 1, 1, bias=False)
        self.norm2 = nn.GroupNorm(groups, dim_out)
        self.act = nn.ReLU(inplace=True)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or dim_in != dim_out:
            self.shortcut = nn.Sequential(
                nn.Conv2d(dim_in, dim_out, 1, stride, bias=False), nn.GroupNorm(groups, dim_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.act(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        return self.act(out + self.shortcut(x))  # type: ignore[no-any-return]


class _Normalise(nn.Module):
    def __init__(self, mean: tuple[float, ...], std: tuple[float, ...]) -> None:
        super().__init__()
        self.register_buffer('mean', torch.tensor(mean).view(1, 3, 1, 1) * 255.0)
        self.register_buffer('std', torch.tensor(std).view(1, 3, 1, 1) * 255.0)

        self.mean: torch.Tensor
        self.std: torch.Tensor

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return (image.float() - self.mean) / self.std


class ResNetEncoder(nn.Module):
    """ResNet-style CNN (GroupNorm, global average pool), trained from scratch by default."""

    def __init__(self, widths: tuple[int, ...] = (64, 128, 256, 512),
                 blocks: tuple[int, ...] = (2, 2, 2, 2), groups: int = 8) -> None:
        super().__init__()
        self.normalise = _Normalise(IMAGENET_MEAN, IMAGENET_STD)
        self.stem = nn.Sequential(
            nn.Conv2d(3, widths[0], 7, 2, 3, bias=False), nn.GroupNorm(groups, widths[0]),
            nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, 1))
        layers: list[nn.Module] = []
        dim_in = widths[0]
        for stage, (width, count) in enumerate(zip(widths, blocks, strict=True)):
            for i in range(count):
                stride = 2 if (i == 0 and stage > 0) else 1
                layers.append(BasicBlock(dim_in, width, stride, groups))
                dim_in = width
        self.stages = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.out_dim = widths[-1]
        self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = self.normalise(image).contiguous(memory_format=torch.channels_last)
        x = self.stages(self.stem(x))
        return self.pool(x).flatten(1)  # type: ignore[no-any-return]


class BackboneEncoder(nn.Module):
    """A timm or open_clip vision backbone with its own pixel normalisation."""

    def __init__(self, backbone: nn.Module, out_dim: int, mean: tuple[float, ...],
                 std: tuple[float, ...]) -> None:
        super().__init__()
        self.normalise = _Normalise(mean, std)
        self.backbone = backbone
        self.out_dim = out_dim

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        out = self.backbone(self.normalise(image))
        return out.flatten(1) if out.dim() > 2 else out  # type: ignore[no-any-return]


def _import(library: str, what: str, pip_name: str) -> Any:
    try:
        return importlib.import_module(library)
    except ImportError as exc:
        raise EncoderError(
            f'{what} needs the {pip_name} package, which is not installed: pip install '
            f'{pip_name} (weights still come from encoder.pretrained_path, nothing '
            'downloads)') from exc


def load_state_dict_file(path: str | Path) -> dict[str, torch.Tensor]:
    """A state_dict from a local ``.pt``/``.pth``/``.bin`` (or ``.safetensors``) file."""
    p = Path(path).expanduser()
    if not p.is_file():
        raise EncoderError(f'pretrained encoder weights {p} do not exist')
    if p.suffix == '.safetensors':
        st = _import('safetensors.torch', f'reading {p.name}', 'safetensors')
        return dict(st.load_file(str(p)))
    try:
        data = torch.load(p, map_location='cpu', weights_only=True)
    except Exception as exc:  # torch raises several types for bad files
        raise EncoderError(f'cannot read pretrained encoder weights {p}: {exc}') from exc
    if isinstance(data, dict) and isinstance(data.get('state_dict'), dict):
        data = data['state_dict']
    if not isinstance(data, dict) or not all(isinstance(v, torch.Tensor) for v in data.values()):
        raise EncoderError(f'{p} does not hold a state_dict (a mapping of names to tensors)')
    return data


def load_pretrained(module: nn.Module, path: str | Path, prefix: str = '') -> None:
    """Load a local state_dict into ``module``; a mismatch names the keys that differ.

    With ``prefix`` (e.g. ``visual.`` of a whole CLIP model), only keys under it are used.
    """
    state = load_state_dict_file(path)
    if prefix and any(k.startswith(prefix) for k in state):
        state = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
    expected = module.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    bad_shapes = [k for k, v in state.items() if k in expected and expected[k].shape != v.shape]
    if missing or unexpected or bad_shapes:
        raise EncoderError(
            f'pretrained weights {path} do not fit the encoder: missing {missing[:5]}, '
            f'unexpected {unexpected[:5]}, wrong shape {bad_shapes[:5]} '
            '(is encoder.name the architecture these weights were saved from?)')
    module.load_state_dict(state, strict=True)


def build_encoder(config: EncoderConfig, load_weights: bool = True) -> nn.Module:
    """The encoder a config asks for; ``load_weights`` False skips ``pretrained_path``
    (a checkpoint carries the trained encoder weights itself)."""
    path = config.pretrained_path if load_weights else ''
    if config.kind == 'resnet':
        encoder: nn.Module = ResNetEncoder(config.widths, config.blocks, config.groups)
        if path:
            load_pretrained(encoder, path)
        return encoder
    if not config.name:
        raise EncoderError(f'encoder kind {config.kind!r} needs encoder.name (the architecture)')
    if config.kind == 'timm':
        timm = _import('timm', "encoder kind 'timm'", 'timm')
        backbone = timm.create_model(config.name, pretrained=False, num_classes=0)
        if path:
            load_pretrained(backbone, path)
        out_dim = config.feature_dim or int(backbone.num_features)
        mean = tuple(backbone.pretrained_cfg.get('mean', IMAGENET_MEAN))
        std = tuple(backbone.pretrained_cfg.get('std', IMAGENET_STD))
        return BackboneEncoder(backbone, out_dim, mean, std)
    open_clip = _import('open_clip', "encoder kind 'open_clip'", 'open-clip-torch')
    model = open_clip.create_model(config.name, pretrained=None)
    visual = model.visual
    if path:
        load_pretrained(visual, path, prefix='visual.')
    out_dim = config.feature_dim or int(getattr(visual, 'output_dim', 0))
    if out_dim <= 0:
        raise EncoderError(f'cannot tell the feature size of {config.name}: set feature_dim')
    return BackboneEncoder(visual, out_dim, CLIP_MEAN, CLIP_STD)
