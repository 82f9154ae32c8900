"""Playing episodes back (bag_replay): which bags, which messages, when, with which stamps."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from robopocket_ros.dataset.catalogue.root import Catalogue, read_bag_meta
from robopocket_ros.dataset.cdr import RawMessage
from robopocket_ros.dataset.errors import DatasetError
from robopocket_ros.dataset.meta import EpisodeMeta
from robopocket_ros.dataset.reading.reader import EpisodeReader
from robopocket_ros.wire.topics import (
    LATCHED_NAMES,
    RIG_TYPES,
    split_device_topic,
    split_rig_topic,
)

DEFAULT_EXCLUDE: tuple[str, ...] = ('episode', 'validity', 'robot/joint_states', 'foresight/')
"""Per-device topics not played by default: episode events (a writer would record the replay
as new episodes) and what the validator and inference publish (they run live on the replay)."""


def replay_sources(path: Path | str) -> list[Path]:
    """The episode bags under ``path``: one bag, a data root, or a directory of bags, in
    start order."""
    where = Path(path).expanduser()
    if (where / 'metadata.yaml').is_file():
        return [where]
    if (where / 'episodes').is_dir():
        return [r.path for r in Catalogue(where).episodes()]
    if where.is_dir():
        bags = [p for p in where.iterdir() if (p / 'metadata.yaml').is_file()]
        return sorted(bags, key=lambda p: (read_bag_meta(p).start_ns, p.name))
    raise DatasetError(f'{where} is neither an episode bag nor a directory of them')


def excluded(relative: str, exclude: Sequence[str]) -> bool:
    """Whether a per-device topic name matches ``exclude`` (a trailing ``/`` is a prefix)."""
    return any(relative.startswith(e) if e.endswith('/') else relative == e for e in exclude)


def played(topic: str, meta: EpisodeMeta, exclude: Sequence[str] = DEFAULT_EXCLUDE,
           device: str = '') -> bool:
    """Whether the replay of an episode plays its ``topic``: a per-device topic not in
    ``exclude``, or a rig take's world alignment (``/rig/<rig>/…`` of its own rig), unless
    the replay renames the devices to one ``device`` (no rig then: the alignment would join
    two devices that are not played)."""
    parts = split_device_topic(topic)
    if parts is not None:
        return not excluded(parts[1], exclude)
    rig = split_rig_topic(topic)
    return (not device and rig is not None and len(meta.devices) == 2 and rig[0] == meta.rig
            and rig[1] in RIG_TYPES)


def is_latched(topic: str) -> bool:
    """Whether ``topic`` is latched state (camera_info, camera/tcp_to_camera, robot_base, a
    rig's world alignment): the one in force is played even from a skipped part."""
    parts = split_device_topic(topic)
    if parts is not None:
        return parts[1] in LATCHED_NAMES
    rig = split_rig_topic(topic)
    return rig is not None and rig[1] in RIG_TYPES


def retarget(topic: str, device: str) -> str:
    """``topic`` moved under ``/<device>/`` (unchanged when ``device`` is empty or the topic
    is not per-device)."""
    parts = split_device_topic(topic)
    if not device or parts is None:
        return topic
    return f'/{device}/{parts[1]}'


@dataclass(frozen=True)
class Scheduled:
    """A message and when to publish it, in ns after the episode's playback starts (which is
    log time ``origin_ns`` of the recording)."""

    due_ns: int
    message: RawMessage
    origin_ns: int


def schedule(reader: EpisodeReader, rate: float = 1.0, start_offset_s: float = 0.0,
             exclude: Sequence[str] = DEFAULT_EXCLUDE, device: str = '') -> Iterator[Scheduled]:
    """An episode's :func:`played` messages in log order, timed from its first log time
    (plus the offset), divided by ``rate``. :func:`is_latched` topics skipped by the offset
    are still played, their last message first, at 0."""
    if rate <= 0:
        raise DatasetError(f'replay rate must be positive, got {rate}')
    wanted = [t for t in reader.topics() if played(t, reader.meta, exclude, device)]
    t0: int | None = None
    offset_ns = round(start_offset_s * 1e9)
    held: dict[str, RawMessage] = {}
    for msg in reader.messages(wanted):
        if t0 is None:
            t0 = msg.log_ns + offset_ns
        if msg.log_ns < t0:
            if is_latched(msg.topic):
                held[msg.topic] = msg
            continue
        for latched in held.values():
            yield Scheduled(0, latched, t0)
        held.clear()
        yield Scheduled(round((msg.log_ns - t0) / rate), msg, t0)
    for latched in held.values():
        yield Scheduled(0, latched, t0 or latched.log_ns)


@dataclass(frozen=True)
class StampMap:
    """Recorded stamps → now: ``new = wall0 + (old - log0) / rate`` (ns), so stamps keep
    their spacing (scaled like the playback) and their offset to the publish times."""

    log0_ns: int
    wall0_ns: int
    rate: float = 1.0

    def __call__(self, stamp_ns: int) -> int:
        return self.wall0_ns + round((stamp_ns - self.log0_ns) / self.rate)
