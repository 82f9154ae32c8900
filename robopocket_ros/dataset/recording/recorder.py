"""Which messages belong to which episode: the dataset writer's logic, without ROS.

The dataset writer node feeds every message of every device, with its publish stamp
(the DDS source timestamp), and the device's episode events into a :class:`Recorder` on
one thread. An episode holds a device's messages published from its ``start`` event to its
``stop`` (or ``abort``) event, judged by publish stamp rather than arrival order, because
DDS does not order messages across topics:

- messages taken just before the ``start`` event (up to ``preroll_ns`` old) but published
  after it are kept back and recorded when the start arrives;
- after ``stop``, the episode stays open ``grace_ns`` (monotonic time) for messages
  published before the stop and for the validator's verdicts on its last frames; each
  such message that arrives extends the grace, so a backlog is drained, not cut;
- the latest latched messages (camera_info, camera/tcp_to_camera, robot_base, and the
  global ``/robot_description``) are written at the start of each episode, stamped with the
  start's publish time, and any published before its stop that arrive while it is open
  (a robot description only when it changed);
- the bag is created when the episode's first frame (``tcp_pose``) arrives: until then its
  messages wait in memory, and an episode that ends with no frame leaves nothing on disk;
- messages the node had to drop (a full queue) make the open episode incomplete, and a
  dropped episode event ends it: nothing is lost silently, nothing stays open forever.

A rig take (docs/rigs.md) is one episode of both arms of a rig: the start of either arm's
phone opens it for both devices (if the other arm's phone is connected and streaming), and
a stop, discard or abort of either ends it; one bag holds both devices' topics, cut at the
same events, and every ack goes to both phones. A rig take also records the rig's world
alignment (``/rig/<rig>/right_world_in_left`` and ``/rig/<rig>/alignment``, latched, from
the rig aligner) that names its two devices: the newest at its start, like the devices'
latched messages, and each new one published before its stop.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections import defaultdict, deque
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from rosbags.interfaces import Qos

from robopocket_ros.dataset.catalogue.index import EpisodeRecord
from robopocket_ros.dataset.cdr import deserialize
from robopocket_ros.dataset.errors import DatasetError
from robopocket_ros.dataset.meta import EpisodeMeta, make_episode_id
from robopocket_ros.dataset.reading.reader import align_frames, replay_trajectory
from robopocket_ros.dataset.recording.root import DataRoot
from robopocket_ros.dataset.recording.tf import LATCHED_QOS, STRING
from robopocket_ros.dataset.recording.writer import EpisodeWriter
from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.wire.topics import (
    JOINT_STATES,
    LATCHED_NAMES,
    ROBOT_DESCRIPTION,
    TCP_POSE,
    VALIDITY,
    device_world_frame,
    split_rig_topic,
)

LOG = logging.getLogger(__name__)

LATE_NAMES = frozenset({VALIDITY, JOINT_STATES})
"""Per-device topics still recorded during the stop grace whatever their publish stamp:
the validator answers after the frame."""
NO_FRAMES = 'no frames were recorded'
"""The reason of the ``discarded`` ack of an episode that ended before its first frame."""
MAX_WAITING = 2000
"""Messages an episode keeps in memory before its first frame; older ones are dropped (and
make the episode incomplete)."""
DRAIN_LIMIT_NS = 10_000_000_000
"""How long past its grace a stopped episode waits for its device's queued messages."""
PARTNER_FRESH_NS = 1_000_000_000
"""A rig take starts only if the other arm's newest frame was published at most this long
before the start."""


@dataclass(frozen=True)
class Incoming:
    """One message of a device as taken from DDS: raw CDR bytes and its publish stamp."""

    device: str
    name: str                 # topic relative to /<device>/
    topic: str
    msgtype: str
    data: bytes
    pub_ns: int
    qos: tuple[Qos, ...] = ()


@dataclass(frozen=True)
class Ack:
    """An ``episode_ack`` for a device's phone (JSON fields of protocol v1)."""

    device: str
    payload: dict[str, Any]


@dataclass(frozen=True)
class Saved:
    """A finished episode: its record, the ``replay`` JSON for each device's phone."""

    device: str
    record: EpisodeRecord
    replays: Mapping[str, dict[str, Any]]


Outcome = Ack | Saved


@dataclass
class _Recording:
    meta: EpisodeMeta                        # meta.devices: every device of the take
    start: EpisodeEvent
    start_pub: int
    started_ns: int
    last_flush_ns: int
    writer: EpisodeWriter | None = None      # created with the first frame
    waiting: deque[Incoming] = field(default_factory=deque)
    stop: EpisodeEvent | None = None
    stop_pub: int = 0
    deadline_ns: int = 0
    dropped: int = 0
    frame_pubs: defaultdict[str, list[int]] = field(
        default_factory=lambda: defaultdict(list))          # tcp_pose written: publish times
    ended: bool = False

    def frames(self, device: str) -> int:
        """The device's frames recorded that the bridge published before the stop (one
        published just after it may be handed over first, from another topic or device:
        it is recorded, but it is not one of the take's)."""
        pubs = self.frame_pubs[device]
        return len(pubs) if self.stop is None else sum(t <= self.stop_pub for t in pubs)


@dataclass(frozen=True)
class _Alignment:
    """The newest message of one of a rig's alignment topics, and the devices it joins."""

    rig: str
    devices: tuple[str, str]          # (left, right)
    msg: Incoming


def _aligned_devices(msg: Incoming) -> tuple[str, str] | None:
    """The (left, right) devices whose worlds a rig alignment message joins, None if it is
    not a usable one: a TransformStamped ``<left>/world → <right>/world`` or the JSON with
    ``left`` and ``right``."""
    try:
        value = deserialize(msg.data, msg.msgtype)
        if msg.msgtype == STRING:
            data = json.loads(value.data)
            return str(data['left']), str(data['right'])
        frames = (str(value.header.frame_id), str(value.child_frame_id))
    except (DatasetError, ValueError, KeyError, TypeError, AttributeError):
        return None
    left, right = (frame.removesuffix('/world') for frame in frames)
    if (device_world_frame(left), device_world_frame(right)) != frames:
        return None
    return left, right


@dataclass
class _DeviceState:
    latched: dict[str, Incoming] = field(default_factory=dict)
    preroll: deque[Incoming] = field(default_factory=deque)
    rec: _Recording | None = None            # shared by both devices of a rig take
    last_frame_ns: int = 0                   # publish stamp of its newest tcp_pose


def _acks(event: EpisodeEvent, devices: Iterable[str], status: str, frames: int = 0,
          invalid: int = 0, reason: str = '') -> list[Outcome]:
    """The ack of ``event`` for the phone of each of ``devices``; a rig arm's acks say
    which device acted."""
    payload: dict[str, Any] = {'episode': event.episode, 'action': event.action,
                               'status': status, 'frames': frames, 'invalid_frames': invalid,
                               'reason': reason}
    if event.rig_arm:
        payload['device'] = event.device
    return [Ack(device, dict(payload)) for device in devices]


def _unique(recs: Iterable[_Recording | None]) -> list[_Recording]:
    """The open recordings among ``recs``, each once (a rig take is every arm's)."""
    out: list[_Recording] = []
    for rec in recs:
        if rec is not None and all(rec is not other for other in out):
            out.append(rec)
    return out


class Recorder:
    """Routes messages and episode events into episode bags (one thread only)."""

    def __init__(self, root: DataRoot, *, preroll_ns: int = 1_000_000_000,
                 grace_ns: int = 300_000_000, flush_ns: int = 1_000_000_000,
                 replay_dt: float = 0.1, max_episode_ns: int = 1800 * 1_000_000_000,
                 min_free_bytes: int = 1_000_000_000) -> None:
        self.root = root
        self.preroll_ns = preroll_ns
        self.grace_ns = grace_ns
        self.flush_ns = flush_ns
        self.replay_dt = replay_dt
        self.max_episode_ns = max_episode_ns
        self.min_free_bytes = min_free_bytes
        self._devices: dict[str, _DeviceState] = {}
        self._description: Incoming | None = None
        self._alignments: dict[str, _Alignment] = {}      # by topic

    def recording(self, device: str) -> bool:
        """Whether an episode of ``device`` is open (including its stop grace)."""
        state = self._devices.get(device)
        return state is not None and state.rec is not None

    def forget(self, device: str) -> bool:
        """Drop an idle device's state (preroll, latched messages) unless it is recording;
        returns whether it was dropped."""
        if self.recording(device):
            return False
        self._devices.pop(device, None)
        return True

    def dropped(self, device: str, count: int, last_pub_ns: int,
                event: bool) -> list[Outcome]:
        """``count`` messages of ``device`` (the last published at ``last_pub_ns``) were
        dropped before reaching the recorder: the open episode they may belong to is marked
        incomplete; a dropped episode event ends it (its stop may be the one lost)."""
        state = self._devices.get(device)
        rec = None if state is None else state.rec
        if rec is None or last_pub_ns < rec.start_pub:
            return []
        rec.dropped += count
        if not event:
            return []
        reason = 'an episode event was dropped (the writer\'s queue was full)'
        LOG.error('%s: episode %s ended: %s', device, rec.start.episode, reason)
        return self._finish(rec, reason)

    # -- input ------------------------------------------------------------------------------

    def robot_description(self, data: bytes, pub_ns: int, now_ns: int) -> list[Outcome]:
        """Take the URDF latched on ``/robot_description`` (CDR std_msgs/String, published at
        ``pub_ns``): every episode records it at its start, and an open one again if it
        changed (the episode writer derives the robot's link TF from it)."""
        if self._description is not None and self._description.data == data:
            return []
        self._description = Incoming('', ROBOT_DESCRIPTION, ROBOT_DESCRIPTION, STRING, data,
                                     pub_ns, (LATCHED_QOS,))
        out: list[Outcome] = []
        for rec in _unique(state.rec for state in self._devices.values()):
            if not rec.ended and (rec.stop is None or pub_ns <= rec.stop_pub):
                out += self._write(rec, replace(self._description, device=rec.start.device,
                                                pub_ns=max(pub_ns, rec.start_pub)), now_ns)
        return out

    def rig_message(self, msg: Incoming, now_ns: int) -> list[Outcome]:
        """Take a message of a rig's world alignment (``msg.topic`` = ``/rig/<rig>/<name>``,
        a name of RIG_TYPES): each take of that rig whose two devices it joins records the
        newest at its start, and an open one every new one published before its stop."""
        split = split_rig_topic(msg.topic)
        devices = _aligned_devices(msg)
        if split is None or devices is None:
            LOG.warning('%s: not a world alignment of two devices; not recorded', msg.topic)
            return []
        alignment = self._alignments[msg.topic] = _Alignment(split[0], devices, msg)
        out: list[Outcome] = []
        for rec in _unique(state.rec for state in self._devices.values()):
            if (self._aligns(alignment, rec.meta) and not rec.ended
                    and (rec.stop is None or msg.pub_ns <= rec.stop_pub)):
                out += self._write(rec, replace(msg, pub_ns=max(msg.pub_ns, rec.start_pub)),
                                   now_ns)
        return out

    @staticmethod
    def _aligns(alignment: _Alignment, meta: EpisodeMeta) -> bool:
        """Whether the alignment is the world alignment of that episode's rig take."""
        return (len(meta.devices) == 2 and meta.rig == alignment.rig
                and meta.devices == alignment.devices)

    def message(self, msg: Incoming, now_ns: int) -> list[Outcome]:
        """Take one message (at monotonic ``now_ns``): record it, or keep it back for an
        episode about to start. During a stop's grace, every message published before the
        stop that still arrives extends the grace (a backlog is drained, not cut)."""
        state = self._devices.setdefault(msg.device, _DeviceState())
        if msg.name in LATCHED_NAMES:
            state.latched[msg.name] = msg
        elif msg.name == TCP_POSE:
            state.last_frame_ns = max(state.last_frame_ns, msg.pub_ns)
        rec = state.rec
        if rec is not None and msg.name in LATCHED_NAMES and (
                rec.stop is None or msg.pub_ns <= rec.stop_pub):
            # Latched state may be delivered late (transient local, e.g. to a subscription
            # made again for a device back from idle): it belongs to the episode.
            return self._write(rec, replace(msg, pub_ns=max(msg.pub_ns, rec.start_pub)),
                               now_ns)
        if rec is not None and msg.pub_ns >= rec.start_pub and (
                rec.stop is None or msg.pub_ns <= rec.stop_pub or msg.name in LATE_NAMES):
            if rec.stop is not None and msg.pub_ns <= rec.stop_pub:
                rec.deadline_ns = max(rec.deadline_ns, now_ns + self.grace_ns)
            return self._write(rec, msg, now_ns)
        state.preroll.append(msg)
        while state.preroll and state.preroll[0].pub_ns < msg.pub_ns - self.preroll_ns:
            state.preroll.popleft()
        return []

    def event(self, event: EpisodeEvent, msg: Incoming, now_ns: int) -> list[Outcome]:
        """Take an episode event (``msg`` is its own message, recorded with the episode)."""
        state = self._devices.setdefault(event.device, _DeviceState())
        if event.action == 'start':
            return self._start(event, msg, now_ns)
        rec = state.rec
        if rec is None or rec.start.episode != event.episode:
            current = 'none' if rec is None else rec.start.episode
            return _acks(event, (event.device,), 'rejected',
                         reason=f'episode {event.episode} is not recording (recording: '
                                f'{current})')
        if rec.stop is not None:
            by = '' if rec.stop.device == event.device else f' from {rec.stop.device}'
            return _acks(event, rec.meta.devices, 'rejected',
                         reason=f'episode {event.episode} is already stopping '
                                f'({rec.stop.action}{by})')
        out = self._write(rec, msg, now_ns)
        if rec.ended:                            # writing failed: the episode is over
            return out
        rec.stop, rec.stop_pub, rec.deadline_ns = event, msg.pub_ns, now_ns + self.grace_ns
        return out

    def poll(self, now_ns: int, queued: Collection[str] = ()) -> list[Outcome]:
        """Finish episodes whose stop grace is over; put recent data on disk. A stopped
        episode of a device in ``queued`` (messages still waiting for the recorder) waits
        for them, up to DRAIN_LIMIT_NS past its grace."""
        out: list[Outcome] = []
        for rec in _unique(state.rec for state in self._devices.values()):
            if rec.ended:
                continue
            if rec.stop is not None and now_ns >= rec.deadline_ns:
                if (not any(device in queued for device in rec.meta.devices)
                        or now_ns >= rec.deadline_ns + DRAIN_LIMIT_NS):
                    out += self._finish(rec)
            elif rec.stop is None and now_ns - rec.started_ns > self.max_episode_ns:
                out += self._finish(rec, f'no stop within max_episode_s '
                                         f'({self.max_episode_ns / 1e9:.0f} s)')
            elif rec.writer is not None and now_ns - rec.last_flush_ns >= self.flush_ns:
                rec.writer.flush(sync=False)
                rec.last_flush_ns = now_ns
                free = self._free_bytes()
                if free < self.min_free_bytes // 2:
                    out += self._finish(rec, f'the disk is nearly full ({free / 1e6:.0f} MB '
                                             f'free in {self.root.root})')
        return out

    def close(self, reason: str) -> list[Outcome]:
        """Finish every open episode now (stopping ones complete, others incomplete)."""
        out: list[Outcome] = []
        for rec in _unique(state.rec for state in self._devices.values()):
            out += self._finish(rec, '' if rec.stop is not None else reason)
        return out

    # -- internals --------------------------------------------------------------------------

    def _take_devices(self, event: EpisodeEvent, start_pub: int
                      ) -> tuple[tuple[str, ...], str]:
        """The devices a start (published at ``start_pub``) records, a rig take's left arm
        first, and, when it cannot start, why not: a rig take needs the other arm's phone
        connected and streaming."""
        if not event.rig_arm:
            return (event.device,), ''
        other = 'right' if event.arm == 'left' else 'left'
        partner = event.partner
        if not partner or partner == event.device:
            return (event.device,), (f'rig {event.rig}: no phone is connected as its {other} '
                                     'arm; connect both phones before a take')
        devices = (event.device, partner) if event.arm == 'left' else (partner, event.device)
        state = self._devices.get(partner)
        last = 0 if state is None else state.last_frame_ns
        if start_pub - last > PARTNER_FRESH_NS:
            return devices, (f'rig {event.rig}: {partner} ({other} arm) sent no frame in the '
                             f'{PARTNER_FRESH_NS / 1e9:g} s before the start; start when both '
                             'phones stream')
        return devices, ''

    def _start(self, event: EpisodeEvent, msg: Incoming, now_ns: int) -> list[Outcome]:
        devices, refusal = self._take_devices(event, msg.pub_ns)
        states = [self._devices.setdefault(device, _DeviceState()) for device in devices]
        out: list[Outcome] = []
        for open_rec in _unique(state.rec for state in states):
            # A start during the previous episode's stop grace ends that one as stopped
            # (complete); only an episode that never got its stop is incomplete.
            out += self._finish(open_rec, '' if open_rec.stop is not None else
                                f'episode {event.episode} started before this one stopped')
        if refusal:
            LOG.error('%s: episode %s refused: %s', event.device, event.episode, refusal)
            return [*out, *_acks(event, devices, 'rejected', reason=refusal)]
        free = self._free_bytes()
        if free < self.min_free_bytes:
            LOG.error('%s: episode %s refused: %.0f MB free in %s', event.device, event.episode,
                      free / 1e6, self.root.root)
            return [*out, *_acks(event, devices, 'rejected',
                                 reason=f'only {free / 1e6:.0f} MB free on the dataset disk '
                                        f'(need {self.min_free_bytes / 1e6:.0f} MB)')]
        try:
            meta = EpisodeMeta(
                episode_id=make_episode_id(event.device, event.stamp_ns, event.episode),
                device=event.device, devices=devices, start_ns=event.stamp_ns,
                client_episode=event.episode, rig=event.rig, arm=event.arm, user=event.user,
                task=event.task, scene=event.scene, kind=event.kind,
                model_version=event.model_version,
            )
        except DatasetError as exc:
            LOG.error('%s: cannot start episode %s: %s', event.device, event.episode, exc)
            return [*out, *_acks(event, devices, 'rejected', reason=f'cannot record: {exc}')]
        rec = _Recording(meta, event, msg.pub_ns, now_ns, now_ns)
        kept = []
        for state in states:
            state.rec = rec
            kept += [m for m in state.preroll if m.pub_ns >= msg.pub_ns]
            state.preroll.clear()
        latched = [m for state in states for m in state.latched.values()]
        if self._description is not None:
            latched.append(replace(self._description, device=event.device))
        latched += [a.msg for a in self._alignments.values() if self._aligns(a, meta)]
        for early in latched:
            out += self._write(rec, replace(early, pub_ns=msg.pub_ns), now_ns)
        out += self._write(rec, msg, now_ns)
        for early in kept:
            if early.name not in LATCHED_NAMES and not rec.ended:
                out += self._write(rec, early, now_ns)
        LOG.info('%s: recording episode %s (%s)', event.device, event.episode,
                 ', '.join(devices))
        return [*out, *_acks(event, devices, 'recording')]

    def _open_bag(self, rec: _Recording, now_ns: int) -> list[Outcome]:
        """Create the episode's bag (its first frame is here) and write what waited."""
        try:
            rec.meta = replace(rec.meta, episode_id=self._new_id(rec.meta.episode_id))
            rec.writer = self.root.begin(rec.meta)
        except (DatasetError, OSError) as exc:
            LOG.error('%s: cannot record episode %s: %s', rec.start.device, rec.start.episode,
                      exc)
            self._end(rec)
            return _acks(rec.stop or rec.start, rec.meta.devices, 'rejected',
                         reason=f'cannot record: {exc}')
        rec.last_flush_ns = now_ns
        LOG.info('%s: episode %s is recorded as %s', rec.start.device, rec.start.episode,
                 rec.meta.episode_id)
        out: list[Outcome] = []
        while rec.waiting and not rec.ended:
            out += self._write(rec, rec.waiting.popleft(), now_ns)
        return out

    def _free_bytes(self) -> int:
        return shutil.disk_usage(self.root.root).free

    def _new_id(self, base: str) -> str:
        candidate, n = base, 2
        while ((self.root.episodes_dir / candidate).exists()
               or (self.root.incoming / candidate).exists()):
            candidate, n = f'{base}-{n}', n + 1
        return candidate

    def _write(self, rec: _Recording, msg: Incoming, now_ns: int) -> list[Outcome]:
        if rec.writer is None:
            rec.waiting.append(msg)
            if msg.name == TCP_POSE:
                return self._open_bag(rec, now_ns)
            if len(rec.waiting) > MAX_WAITING:
                rec.waiting.popleft()
                rec.dropped += 1
            return []
        try:
            rec.writer.write(msg.topic, msg.msgtype, msg.data, msg.pub_ns, msg.qos)
        except DatasetError as exc:
            LOG.warning('%s: not recorded: %s', msg.topic, exc)
            return []
        except OSError as exc:
            LOG.error('%s: writing episode %s failed: %s', msg.device, rec.start.episode, exc)
            return self._finish(rec, f'writing failed: {exc}')
        if msg.name == TCP_POSE:
            rec.frame_pubs[msg.device].append(msg.pub_ns)
        return []

    def _end(self, rec: _Recording) -> None:
        """The recording is over for every device of it."""
        rec.ended = True
        for device in rec.meta.devices:
            state = self._devices.get(device)
            if state is not None and state.rec is rec:
                state.rec = None

    def _sent(self, rec: _Recording) -> dict[str, int]:
        """Frames the bridge published per device of the take, as far as the ending event
        says (the acting device's ``frames``, the other arm's ``partner_frames``)."""
        stop = rec.stop
        if stop is None:
            return {}
        counts = {stop.device: stop.frames}
        others = [device for device in rec.meta.devices if device != stop.device]
        if others:
            counts[others[0]] = stop.partner_frames
        return {device: n for device, n in counts.items() if n is not None}

    def _missing(self, rec: _Recording, sent: Mapping[str, int]) -> str:
        """Why the take is short of frames the bridge published ('' if it is not)."""
        assert rec.writer is not None
        if len(rec.meta.devices) == 1:
            count = sent.get(rec.start.device)
            if count is None or rec.frames(rec.start.device) == count:
                return ''
            return (f'{rec.frames(rec.start.device)} of the {count} frames the bridge published '
                    'were recorded')
        short = [f'{rec.frames(device)} of the {count} frames the bridge published for '
                 f'{device}' for device, count in sent.items() if rec.frames(device) != count]
        return ' and '.join(short) + ' were recorded' if short else ''

    def _finish(self, rec: _Recording, reason: str = '') -> list[Outcome]:
        """End the episode after its stop grace: a discard drops it (the grace only lets its
        last frames arrive, so the ack counts them), anything else is saved. An episode
        that never got a frame leaves nothing on disk."""
        self._end(rec)
        devices = rec.meta.devices
        stop = rec.stop or rec.start
        sent = self._sent(rec)
        if rec.writer is None:
            if sum(sent.values()):
                why = f'0 of the {sum(sent.values())} frames the bridge published were ' \
                      'recorded; nothing was saved'
                LOG.error('%s: episode %s: %s', stop.device, stop.episode, why)
                return _acks(stop, devices, 'rejected', reason=why)
            LOG.info('%s: episode %s ended with no frame: nothing saved', stop.device,
                     stop.episode)
            return _acks(stop, devices, 'discarded', reason=NO_FRAMES)
        if rec.stop is not None and rec.stop.action == 'discard':
            count = rec.writer.frames
            rec.writer.abort()
            LOG.info('%s: discarded episode %s (%d frames)', stop.device, stop.episode, count)
            return _acks(stop, devices, 'discarded', frames=count)
        if not reason:
            reason = self._missing(rec, sent)
            if reason:
                LOG.error('%s: episode %s: %s', stop.device, rec.start.episode, reason)
        if not reason and rec.dropped:
            reason = (f'{rec.dropped} messages were dropped before they could be recorded '
                      '(a queue of the writer was full)')
            LOG.error('%s: episode %s: %s', stop.device, rec.start.episode, reason)
        status = 'complete' if rec.stop is not None and rec.stop.action == 'stop' and \
            not reason else 'incomplete'
        why = reason or (rec.stop.reason if rec.stop is not None else '')
        if rec.stop is not None and rec.stop.action == 'abort':
            why = why or 'the phone disconnected mid-episode'
            if len(devices) > 1 and not reason:
                why = f'{stop.device} ({stop.arm} arm): {why}'
        stop_ns = rec.stop.stamp_ns if rec.stop is not None else rec.writer.last_ns
        if rec.stop is not None and rec.stop.action == 'stop':   # the phone's labels
            rec.writer.meta = replace(rec.writer.meta, outcome=rec.stop.outcome,
                                      tags=rec.stop.tags)
        try:
            record = rec.writer.finish(status, stop_ns, why)
        except (DatasetError, OSError) as exc:
            LOG.error('%s: episode %s could not be finished (%s); it stays in %s for '
                      'recovery at the next start', stop.device, rec.start.episode, exc,
                      rec.writer.path)
            return _acks(stop, devices, 'rejected', frames=rec.writer.frames,
                         reason=f'could not be saved: {exc}')
        meta = record.meta
        LOG.info('%s: saved episode %s (%s, %d frames, %d invalid) at %s', stop.device,
                 rec.start.episode, meta.status, meta.frames, meta.invalid_frames, record.path)
        replays = {device: replay_trajectory(
            rec.start.episode, align_frames(rec.writer.track, device, images=False),
            self.replay_dt) for device in devices}
        acks = _acks(stop, devices, 'saved', meta.frames, meta.invalid_frames, why)
        return [*acks, Saved(stop.device, record, replays)]
