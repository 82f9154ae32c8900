"""A cheap structural check of a JPEG before a frame that carries it is accepted.

It walks the marker segments from SOI to the first SOS (each a two-byte length; no entropy
data is decoded) and checks the end: SOI, well-formed segments, a frame header (SOF) with a
size of 1 … ``max_side`` pixels and 1, 3 or 4 components, a scan (SOS), and EOI as the last
two bytes. What this passes, a decoder can at least start on; random bytes, a truncated
file, or an HTML page behind ``FF D8 FF`` fail it. It reads only the segment headers.
"""

from __future__ import annotations

import struct

from robopocket_ros.protocol.errors import JpegError

SOI, EOI, SOS = 0xD8, 0xD9, 0xDA
_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE,
                  0xCF})
_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})
"""Markers without a length (TEM, RST0–7)."""
_MAX_SEGMENTS = 256
"""Header segments looked at at most before the scan (a real JPEG has a dozen)."""


def jpeg_size(data: bytes, max_side: int) -> tuple[int, int]:
    """``(width, height)`` of a well-formed JPEG; JpegError otherwise."""
    if len(data) < 4:
        raise JpegError(f'is {len(data)} bytes: too short for a JPEG')
    if data[0] != 0xFF or data[1] != SOI:
        raise JpegError('does not start with SOI (ffd8)')
    if data[-2:] != b'\xff\xd9':
        raise JpegError(f'does not end with EOI (ffd9): last bytes {data[-2:].hex()}')
    pos, size = 2, None
    for _ in range(_MAX_SEGMENTS):
        if pos + 4 > len(data) or data[pos] != 0xFF:
            raise JpegError(f'no marker at byte {pos}')
        while data[pos + 1] == 0xFF and pos + 5 <= len(data):   # fill bytes
            pos += 1
        marker = data[pos + 1]
        if marker in _STANDALONE:
            pos += 2
            continue
        (length,) = struct.unpack_from('>H', data, pos + 2)
        if length < 2 or pos + 2 + length > len(data):
            raise JpegError(f'segment ff{marker:02x} at byte {pos} has a bad length {length}')
        if marker in _SOF:
            if length < 8:
                raise JpegError(f'frame header at byte {pos} is too short')
            height, width, components = struct.unpack_from('>HHB', data, pos + 5)
            if not (1 <= width <= max_side and 1 <= height <= max_side):
                raise JpegError(f'frame size {width}×{height} is not within 1 … {max_side}')
            if components not in (1, 3, 4):
                raise JpegError(f'frame has {components} components')
            size = (width, height)
        elif marker == SOS:
            if size is None:
                raise JpegError('scan before any frame header (SOF)')
            return size
        elif marker == EOI:
            raise JpegError(f'EOI at byte {pos} before any scan')
        pos += 2 + length
    raise JpegError(f'no scan within {_MAX_SEGMENTS} segments')
