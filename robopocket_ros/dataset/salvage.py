"""Read what a crash left of an MCAP file: every message in the complete records.

rosbags writes schemas, channels and messages inside chunks and the index and footer only
on close, so a killed writer leaves a file of whole chunks followed by at most one partial
record. :func:`salvage_mcap` walks the records from the start and stops at the first one
that is cut off or corrupt.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

MAGIC = b'\x89MCAP0\r\n'
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_FOOTER, _OP_DATA_END = 0x02, 0x0F


@dataclass(frozen=True)
class SalvagedChannel:
    """One channel (topic) of a salvaged file."""

    topic: str
    msgtype: str
    encoding: str
    metadata: dict[str, str]


@dataclass
class Salvage:
    """The readable part of an MCAP file: channels and ``(channel_id, log_time, data)``."""

    channels: dict[int, SalvagedChannel] = field(default_factory=dict)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)
    complete: bool = False
    stopped_at: str = ''


class _CutOffError(Exception):
    """The data ends inside a record."""


class _Buf:
    def __init__(self, data: memoryview) -> None:
        self.data = data
        self.pos = 0

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > len(self.data):
            raise _CutOffError
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return int(struct.unpack('<H', self.take(2))[0])

    def u32(self) -> int:
        return int(struct.unpack('<I', self.take(4))[0])

    def u64(self) -> int:
        return int(struct.unpack('<Q', self.take(8))[0])

    def string(self) -> str:
        return bytes(self.take(self.u32())).decode('utf8')

    def at_end(self) -> bool:
        return self.pos >= len(self.data)


def _records(buf: _Buf, out: Salvage, schemas: dict[int, str], top: bool) -> None:
    while not buf.at_end():
        op = buf.take(1)[0]
        body = _Buf(buf.take(buf.u64()))
        if op == _OP_SCHEMA:
            sid = body.u16()
            schemas[sid] = body.string()
        elif op == _OP_CHANNEL:
            cid, sid = body.u16(), body.u16()
            topic, encoding = body.string(), body.string()
            meta_buf = _Buf(body.take(body.u32()))
            metadata: dict[str, str] = {}
            while not meta_buf.at_end():
                key = meta_buf.string()
                metadata[key] = meta_buf.string()
            out.channels[cid] = SalvagedChannel(topic, schemas.get(sid, ''), encoding, metadata)
        elif op == _OP_MESSAGE:
            cid = body.u16()
            body.u32()
            log_time = body.u64()
            body.u64()
            out.messages.append((cid, log_time, bytes(body.take(len(body.data) - body.pos))))
        elif op == _OP_CHUNK and top:
            body.take(24)
            body.u32()
            compression = body.string()
            if compression:
                raise ValueError(f'compressed chunk ({compression}) cannot be salvaged')
            _records(_Buf(body.take(body.u64())), out, schemas, top=False)
        elif op in (_OP_DATA_END, _OP_FOOTER) and top:
            out.complete = True
            return


def salvage_mcap(path: Path) -> Salvage:
    """The messages of the complete records of ``path``; never raises on a cut-off file."""
    out = Salvage()
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        out.stopped_at = 'no MCAP magic at the start of the file'
        return out
    buf = _Buf(memoryview(data)[len(MAGIC):])
    pending = Salvage()
    try:
        _records(buf, pending, {}, top=True)
    except _CutOffError:
        out.stopped_at = f'file cut off in a record near byte {len(MAGIC) + buf.pos}'
    except (ValueError, UnicodeDecodeError, struct.error) as exc:
        out.stopped_at = f'corrupt record near byte {len(MAGIC) + buf.pos}: {exc}'
    out.channels = pending.channels
    out.messages = [m for m in pending.messages if m[0] in pending.channels]
    out.complete = pending.complete
    return out
