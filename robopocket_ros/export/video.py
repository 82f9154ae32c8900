"""MP4 files of RGB frames at a fixed rate, written and read with PyAV (the ``export`` extra).

Frame ``n`` of a file is stamped ``n / fps`` seconds exactly. The codec is AV1 (libsvtav1,
yuv420p, a keyframe every 2 frames, CRF 30, LeRobot's defaults); where the encoder refuses
the stream, H.264 (libx264) with the same settings.
"""

from __future__ import annotations

import fractions
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from robopocket_ros.export.errors import ExportError
from robopocket_ros.export.source import require

CODECS: tuple[tuple[str, dict[str, str]], ...] = (
    ('libsvtav1', {'g': '2', 'crf': '30', 'preset': '12'}),
    ('libx264', {'g': '2', 'crf': '30'}),
)
"""Encoders in order of preference, with their options."""
PIX_FMT = 'yuv420p'
UNSEEN_RATIO = 0.02
"""Compressed / raw size assumed for frames the encoder has not given out yet (AV1 at CRF
30 gives about 1:50 on camera images or better)."""


class VideoWriter:
    """One MP4 file being written; frames must all be ``(height, width, 3)`` uint8 RGB."""

    def __init__(self, path: Path, fps: int, height: int, width: int) -> None:
        av = require('av')
        os.environ.setdefault('SVT_LOG', '1')     # SVT-AV1: errors only on stderr
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.frames = 0
        self.packets = 0
        self.bytes = 0
        self._raw_frame_bytes = height * width * 3
        self._time_base = fractions.Fraction(1, fps)
        self._av = av
        self._container: Any = None
        self._stream: Any = None
        errors = []
        for codec, options in CODECS:
            container = av.open(str(path), 'w')
            try:
                stream = container.add_stream(codec, rate=fps, options=options)
                stream.pix_fmt = PIX_FMT
                stream.width, stream.height = width, height
                stream.time_base = self._time_base
                stream.codec_context.open()
            except (av.error.FFmpegError, ValueError) as exc:
                container.close()
                errors.append(f'{codec}: {exc}')
                continue
            self._container, self._stream = container, stream
            return
        raise ExportError(f'cannot encode {width}×{height} video: {"; ".join(errors)}')

    def write(self, rgb: npt.NDArray[np.uint8]) -> None:
        """Append one frame."""
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format='rgb24')
        frame.pts = self.frames
        frame.time_base = self._time_base
        self._mux(self._stream.encode(frame))
        self.frames += 1

    @property
    def size_estimate(self) -> int:
        """Bytes the file will have for the frames written so far (the encoder holds some
        frames back: the bytes per frame muxed so far times the frames written; before its
        first packet, :data:`UNSEEN_RATIO` of the raw frames)."""
        if self.packets:
            return self.bytes * self.frames // self.packets
        return int(self.frames * self._raw_frame_bytes * UNSEEN_RATIO)

    def close(self) -> None:
        """Flush the encoder and finish the file."""
        self._mux(self._stream.encode())
        self._container.close()

    def _mux(self, packets: list[Any]) -> None:
        for packet in packets:
            self.packets += 1
            self.bytes += packet.size
            self._container.mux(packet)


def video_info(path: Path) -> dict[str, Any]:
    """The ``info`` block LeRobot keeps on a video feature (``video.*`` keys)."""
    av = require('av')
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return {'video.height': stream.height, 'video.width': stream.width,
                'video.codec': stream.codec.canonical_name, 'video.pix_fmt': stream.pix_fmt,
                'video.is_depth_map': False, 'video.fps': int(stream.base_rate),
                'video.channels': 3, 'has_audio': False}


def decode_frames(path: Path) -> Iterator[tuple[float, npt.NDArray[np.uint8]]]:
    """Every frame of an MP4 file in order: (seconds, RGB (H, W, 3) uint8)."""
    av = require('av')
    with av.open(str(path)) as container:
        for frame in container.decode(container.streams.video[0]):
            yield float(frame.time), frame.to_ndarray(format='rgb24')
