"""Model backends: eager torch (the reference) or the network compiled by OpenVINO.

``openvino`` converts the encoder and the U-Net of a :class:`DiffusionModel` with
OpenVINO's torch conversion and compiles them for the CPU in fp32 (its default on CPUs
with AMX or AVX-512 BF16 would be bf16); the DDIM loop, its noise and the normaliser stay
in torch, so a seeded query draws the same noise as eager. The build checks each compiled
part against its torch module once and refuses one that differs. Measured in
docs/benchmarks.md ("Model speed"); OpenVINO has no CUDA device, so CUDA stays eager.
"""

from __future__ import annotations

import importlib
import threading
import warnings
from typing import Any, Literal, get_args

import torch
from torch import nn

from robopocket_ros.policy.errors import BackendError
from robopocket_ros.policy.model import Denoiser, DiffusionModel, Encoder

Backend = Literal['auto', 'eager', 'openvino']
BACKENDS: tuple[Backend, ...] = get_args(Backend)
PARITY_TOLERANCE = 1e-4
"""Largest difference (absolute, and relative to the output) a compiled part may show
against its torch module on the build's check inputs (where torch's output is finite)."""


def resolve_backend(backend: str, device: torch.device) -> Literal['eager', 'openvino']:
    """``auto`` is OpenVINO on the CPU and eager on CUDA; ``openvino`` on CUDA is an error."""
    if backend not in BACKENDS:
        raise BackendError(f'backend {backend!r} not in {BACKENDS}')
    if backend == 'auto':
        return 'openvino' if device.type == 'cpu' else 'eager'
    if backend == 'openvino' and device.type != 'cpu':
        raise BackendError(f"backend 'openvino' runs on the CPU, not on {device}; use backend "
                           "'auto' or 'eager' there")
    return backend  # type: ignore[return-value]


class _CompiledPart:
    """One module compiled by OpenVINO, called with tensors like the module (one call at a
    time: an infer request is not re-entrant)."""

    def __init__(self, ov: Any, module: nn.Module, example: tuple[torch.Tensor, ...],
                 threads: int) -> None:
        name = type(module).__name__
        try:
            with warnings.catch_warnings():  # OpenVINO traces with torch.jit: its warnings
                warnings.simplefilter('ignore', torch.jit.TracerWarning)  # type: ignore[attr-defined]
                warnings.filterwarnings('ignore', r'`torch\.jit\.trace', DeprecationWarning)
                converted = ov.convert_model(module, example_input=example)
            compiled = ov.Core().compile_model(converted, 'CPU', {
                'INFERENCE_PRECISION_HINT': 'f32', 'INFERENCE_NUM_THREADS': threads,
                'PERFORMANCE_HINT': 'LATENCY', 'ENABLE_CPU_PINNING': False})
        except Exception as exc:  # OpenVINO raises RuntimeError and its own types
            raise BackendError(f'OpenVINO cannot compile the {name}: {exc}; set backend '
                               "'eager'") from exc
        self._request = compiled.create_infer_request()
        self._lock = threading.Lock()
        with torch.no_grad():
            expected = module(*example)
        got = self(*example)
        # weights that overflow are the probe prediction's to reject, not a backend fault
        if expected.isfinite().all() and not torch.allclose(
                got, expected, rtol=PARITY_TOLERANCE, atol=PARITY_TOLERANCE):
            raise BackendError(
                f'the {name} compiled by OpenVINO differs from torch by up to '
                f'{float((got - expected).abs().max()):.3g}; set backend \'eager\'')

    def __call__(self, *inputs: torch.Tensor) -> torch.Tensor:
        arrays = [t.detach().contiguous().numpy() for t in inputs]
        with self._lock:
            out = self._request.infer(arrays)[0]
        return torch.from_numpy(out)


@torch.inference_mode(False)  # tracing needs normal tensors, even inside inference mode
def compile_openvino(model: DiffusionModel) -> tuple[Encoder | None, Denoiser]:
    """The encoder (None without an image) and U-Net of a CPU ``model`` compiled by
    OpenVINO, with as many threads as torch's intra-op count."""
    try:
        ov = importlib.import_module('openvino')
    except ImportError as exc:
        raise BackendError("backend 'openvino' needs the openvino package, which is not "
                           "installed: pip install openvino, or set backend 'eager'") from exc
    threads = torch.get_num_threads()
    cfg = model.config
    gen = torch.Generator().manual_seed(0)
    encoder = None
    if model.encoder is not None:
        size = cfg.observation.image_size or 0
        image = torch.randint(0, 256, (2, 3, size, size), generator=gen, dtype=torch.uint8)
        encoder = _CompiledPart(ov, model.encoder, (image,), threads)
    sample = torch.randn((2, cfg.pred_horizon, cfg.action_dim), generator=gen)
    steps = torch.full((2,), model.sampler.timesteps[0], dtype=torch.long)
    cond = torch.randn((2, model.condition_dim), generator=gen)
    return encoder, _CompiledPart(ov, model.unet, (sample, steps, cond), threads)
