"""Message adapter cost: 640×480 rgb8 Image and an ~80 KB JPEG CompressedImage, each
direction, next to a plain copy of the same bytes (the floor any conversion pays).

    .venv/bin/python bench/adapters.py [--iterations N]

Prints a table, then one JSON line. Goal: every conversion ≤ 1 ms.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from robopocket_ros.domain.observation import encode_jpeg
from robopocket_ros.msg_adapters.image import compressed_to_msg, image_from_msg, image_to_msg
from robopocket_ros.wire.decode import jpeg_of

WIDTH, HEIGHT = 640, 480


def scene() -> np.ndarray:
    """A textured 640×480 RGB frame whose JPEG is about the size a phone sends."""
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH]
    base = np.stack([128 + 100 * np.sin(x / 23.0 + c) * np.cos(y / 31.0 - c)
                     for c in (0.0, 1.0, 2.0)], axis=-1)
    noisy = base + rng.normal(0.0, 9.0, base.shape)
    return np.clip(noisy, 0, 255).astype(np.uint8)


def timed(fn: Callable[[], Any], iterations: int) -> tuple[float, float]:
    """p50 and p95 in milliseconds of ``fn()`` after a short warm-up."""
    for _ in range(min(50, iterations)):
        fn()
    samples = np.empty(iterations)
    for i in range(iterations):
        t0 = time.perf_counter_ns()
        fn()
        samples[i] = time.perf_counter_ns() - t0
    p50, p95 = np.percentile(samples, [50, 95]) / 1e6
    return float(p50), float(p95)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--iterations', type=int, default=2000)
    n = parser.parse_args().iterations

    rgb = scene()
    jpeg = encode_jpeg(rgb, quality=86)
    image_msg = image_to_msg(rgb, 'rgb8', 1, 'cam')
    jpeg_msg = compressed_to_msg(jpeg, 1, 'cam')
    raw, coded = memoryview(rgb.tobytes()), memoryview(jpeg)

    rows = {
        'image_to_msg': timed(lambda: image_to_msg(rgb, 'rgb8', 1, 'cam'), n),
        'image_from_msg': timed(lambda: image_from_msg(image_msg), n),
        'image_from_msg+copy': timed(lambda: np.copy(image_from_msg(image_msg)), n),
        'copy 921,600 B (bytes)': timed(lambda: bytes(raw), n),
        'copy 921,600 B (np.copy)': timed(lambda: np.copy(rgb), n),
        'compressed_to_msg': timed(lambda: compressed_to_msg(jpeg, 1, 'cam'), n),
        'jpeg_of': timed(lambda: jpeg_of(jpeg_msg)[0], n),
        f'copy {len(jpeg):,} B (bytes)': timed(lambda: bytes(coded), n),
    }
    print(f'{"operation":<28} {"p50 ms":>8} {"p95 ms":>8}')
    for name, (p50, p95) in rows.items():
        print(f'{name:<28} {p50:8.3f} {p95:8.3f}')

    figures: dict[str, Any] = {'bench': 'adapters', 'iterations': n, 'jpeg_bytes': len(jpeg)}
    keys = {'image_to_msg': 'image_to_msg', 'image_from_msg': 'image_from_msg',
            'image_from_msg+copy': 'image_from_msg_copy',
            'copy 921,600 B (bytes)': 'image_bytes_copy',
            'copy 921,600 B (np.copy)': 'image_np_copy',
            'compressed_to_msg': 'compressed_to_msg',
            'jpeg_of': 'jpeg_of',
            f'copy {len(jpeg):,} B (bytes)': 'jpeg_bytes_copy'}
    for name, key in keys.items():
        figures[f'{key}_p50_ms'], figures[f'{key}_p95_ms'] = (round(v, 4) for v in rows[name])
    print(json.dumps(figures))


if __name__ == '__main__':
    main()
