"""Read what a crash left of an MCAP file: every message in the complete records.

rosbags writes schemas, channels and messages inside chunks and the index and footer only
on close, so a killed writer leaves a file of whole chunks followed by at most one partial
record. :func:`salvage_mcap` reads the records in order with ``mcap``'s own stream reader
and stops at the first one that is cut off or corrupt (a chunk is read whole, with its CRC
checked, before any of its messages is taken).
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.records import Channel, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader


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


class _WholeReads(io.BytesIO):
    """The file's bytes; a read that the data cannot fill raises EndOfFile.

    ``mcap``'s reader takes a short read as the record's contents; at the cut-off end of a
    crashed file that would be half a record.
    """

    def read(self, size: int | None = -1, /) -> bytes:
        data = super().read(size)
        if size is not None and size >= 0 and len(data) < size:
            raise EndOfFile()
        return data


def salvage_mcap(path: Path) -> Salvage:
    """The messages of the complete records of ``path``; never raises on a cut-off file."""
    out = Salvage()
    data = _WholeReads(path.read_bytes())
    schemas: dict[int, str] = {}
    channels: dict[int, SalvagedChannel] = {}
    messages: list[tuple[int, int, bytes]] = []
    try:
        for record in StreamReader(data, validate_crcs=True).records:
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                channels[record.id] = SalvagedChannel(
                    record.topic, schemas.get(record.schema_id, ''), record.message_encoding,
                    dict(record.metadata))
            elif isinstance(record, Message):
                messages.append((record.channel_id, record.log_time, record.data))
            elif isinstance(record, (DataEnd, Footer)):
                out.complete = True
                break
    except InvalidMagic:
        out.stopped_at = 'no MCAP magic at the start of the file'
    except EndOfFile:
        out.stopped_at = f'file cut off in a record near byte {data.tell()}'
    except (McapError, ValueError, UnicodeDecodeError, struct.error) as exc:
        out.stopped_at = f'corrupt record near byte {data.tell()}: {exc}'
    out.channels = channels
    out.messages = [m for m in messages if m[0] in channels]
    return out
