"""Recorder: which messages belong to an episode, by publish stamp, without DDS."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from dataset_helpers import frame_messages, pose_at, robot_base_message, validity_message
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from robopocket_ros.dataset import DataRoot, EpisodeReader
from robopocket_ros.dataset.recording.queues import DeviceQueues
from robopocket_ros.dataset.recording.recorder import NO_FRAMES, Ack, Incoming, Recorder, Saved
from robopocket_ros.domain.events import EpisodeAction, EpisodeEvent
from robopocket_ros.wire.topics import split_device_topic

DEV = 'pocket_left'
MS = 1_000_000
T0 = 1_700_000_000_000_000_000


@pytest.fixture
def root(tmp_path: Path) -> Iterator[DataRoot]:
    data = DataRoot(tmp_path / 'data')
    data.acquire()
    yield data
    data.release()


def incoming(topic: str, msgtype: str, data: bytes, pub_ns: int) -> Incoming:
    parts = split_device_topic(topic)
    assert parts is not None
    return Incoming(parts[0], parts[1], topic, msgtype, data, pub_ns)


def frame(i: int, pub_ns: int) -> list[Incoming]:
    """Frame ``i`` (pose x = i cm) published at ``pub_ns``."""
    return [incoming(t, m, d, pub_ns) for t, m, d, _ in
            frame_messages(DEV, T0 + i * 33 * MS, pose_at(0.01 * i), 0.001 * i)]


def event(action: EpisodeAction, pub_ns: int, episode: str = 'e1', frames: int | None = None,
          ) -> tuple[EpisodeEvent, Incoming]:
    ev = EpisodeEvent(action=action, episode=episode, device=DEV, stamp_ns=pub_ns,
                      frames=frames)
    return ev, incoming(f'/{DEV}/episode', 'std_msgs/msg/String',
                        serialize_message(String(data=ev.to_json())), pub_ns)


def feed(rec: Recorder, msgs: list[Incoming], now: int) -> list[object]:
    out: list[object] = []
    for m in msgs:
        out += rec.message(m, now)
    return out


def saved_xs(outcomes: list[object]) -> list[float]:
    (saved,) = [o for o in outcomes if isinstance(o, Saved)]
    with EpisodeReader(saved.record) as reader:
        return [round(float(f.tcp_pose[0, 3]), 6) for f in reader.frames()]


def test_messages_published_after_start_but_taken_before_it_are_recorded(
        root: DataRoot) -> None:
    rec = Recorder(root, grace_ns=100 * MS)
    feed(rec, frame(0, T0 - 5 * MS), 0)          # before the start: not part of it
    feed(rec, frame(1, T0 + 5 * MS), 0)          # after the start, taken first
    rec.event(*event('start', T0), 0)
    feed(rec, frame(2, T0 + 40 * MS), 0)
    rec.event(*event('stop', T0 + 50 * MS), 0)
    out = rec.poll(100 * MS)
    assert saved_xs(out) == [0.01, 0.02]


def test_after_stop_earlier_messages_and_late_verdicts_are_kept_later_ones_are_not(
        root: DataRoot) -> None:
    rec = Recorder(root, grace_ns=100 * MS)
    rec.event(*event('start', T0), 0)
    feed(rec, frame(0, T0 + 1 * MS), 0)
    rec.event(*event('stop', T0 + 50 * MS), 0)
    feed(rec, frame(1, T0 + 40 * MS), 60 * MS)   # published before the stop: kept
    feed(rec, frame(2, T0 + 60 * MS), 70 * MS)   # published after the stop: not
    t, m, d, _ = validity_message(DEV, [(0, T0, False)], 0)
    rec.message(incoming(t, m, d, T0 + 80 * MS), 80 * MS)
    assert rec.poll(150 * MS) == []              # the grace was extended to 160 ms
    out = rec.poll(160 * MS)
    assert saved_xs(out) == [0.0, 0.01]
    (ack,) = [o for o in out if isinstance(o, Ack)]
    assert (ack.payload['frames'], ack.payload['invalid_frames']) == (2, 1)


@pytest.mark.parametrize(('sent', 'status', 'reason'), [
    (2, 'complete', ''),
    (3, 'incomplete', '2 of the 3 frames the bridge published were recorded'),
])
def test_an_episode_missing_frames_the_bridge_published_is_saved_incomplete_saying_so(
        root: DataRoot, sent: int, status: str, reason: str) -> None:
    rec = Recorder(root, grace_ns=100 * MS)
    rec.event(*event('start', T0), 0)
    feed(rec, frame(0, T0 + 1 * MS), 0)
    feed(rec, frame(1, T0 + 2 * MS), 0)          # frame 2 was published but never arrived
    rec.event(*event('stop', T0 + 50 * MS, frames=sent), 0)
    out = rec.poll(150 * MS)
    (saved,) = [o for o in out if isinstance(o, Saved)]
    (ack,) = [o for o in out if isinstance(o, Ack)]
    assert (saved.record.meta.status, saved.record.meta.reason) == (status, reason)
    assert (ack.payload['status'], ack.payload['reason']) == ('saved', reason)


def test_latched_state_is_written_at_the_start_of_each_episode(root: DataRoot) -> None:
    rec = Recorder(root, grace_ns=0)
    t, m, d, _ = robot_base_message(DEV, pose_at(0.5), 0)
    rec.message(incoming(t, m, d, T0 - 10 * 10**9), 0)
    saved = []
    for n, name in enumerate(('e1', 'e2')):
        start = T0 + n * 10**9
        rec.event(*event('start', start, name), 0)
        feed(rec, frame(0, start + MS), 0)
        rec.event(*event('stop', start + 2 * MS, name), 0)
        saved += [o for o in rec.poll(1) if isinstance(o, Saved)]
    for s in saved:
        with EpisodeReader(s.record) as reader:
            base = reader.robot_base()
            assert base is not None and base[0, 3] == pytest.approx(0.5)


def test_an_episode_without_a_stop_is_saved_incomplete_after_max_episode_s(
        root: DataRoot) -> None:
    rec = Recorder(root, max_episode_ns=10 * 10**9)
    rec.event(*event('start', T0), 0)
    feed(rec, frame(0, T0 + MS), 0)
    assert rec.poll(10 * 10**9) == []
    out = rec.poll(10 * 10**9 + 1)
    (saved,) = [o for o in out if isinstance(o, Saved)]
    assert (saved.record.meta.status, saved.record.meta.reason) == (
        'incomplete', 'no stop within max_episode_s (10 s)')
    assert not rec.recording(DEV)


def test_a_start_is_refused_when_the_disk_is_too_full(root: DataRoot) -> None:
    rec = Recorder(root, min_free_bytes=10**18)  # more than any disk has
    (ack,) = rec.event(*event('start', T0), 0)
    assert isinstance(ack, Ack) and ack.payload['status'] == 'rejected'
    assert ack.payload['reason'].startswith('only ')
    assert not rec.recording(DEV)
    assert list(root.incoming.iterdir()) == []


def test_a_start_while_recording_saves_the_open_episode_incomplete(root: DataRoot) -> None:
    rec = Recorder(root)
    rec.event(*event('start', T0, 'e1'), 0)
    feed(rec, frame(0, T0 + MS), 0)
    out = rec.event(*event('start', T0 + 10 * MS, 'e2'), 0)
    (saved,) = [o for o in out if isinstance(o, Saved)]
    assert (saved.record.meta.client_episode, saved.record.meta.status) == ('e1', 'incomplete')
    assert saved.record.meta.reason == 'episode e2 started before this one stopped'
    assert [o.payload['status'] for o in out if isinstance(o, Ack)] == ['saved', 'recording']


def test_a_start_during_the_stop_grace_saves_the_stopped_episode_complete(
        root: DataRoot) -> None:
    rec = Recorder(root, grace_ns=300 * MS)      # a correction right after a hand-back
    rec.event(*event('start', T0, 'e1'), 0)
    feed(rec, frame(0, T0 + MS), 0)
    rec.event(*event('stop', T0 + 10 * MS, 'e1'), 10 * MS)
    out = rec.event(*event('start', T0 + 20 * MS, 'e2'), 20 * MS)
    (saved,) = [o for o in out if isinstance(o, Saved)]
    assert (saved.record.meta.client_episode, saved.record.meta.status) == ('e1', 'complete')
    assert saved.record.meta.reason == ''
    assert [o.payload['status'] for o in out if isinstance(o, Ack)] == ['saved', 'recording']


def test_an_episode_with_no_frame_leaves_nothing_on_disk(root: DataRoot) -> None:
    rec = Recorder(root, grace_ns=0)
    assert [a.payload['status'] for a in rec.event(*event('start', T0), 0)] == ['recording']
    t, m, d, _ = robot_base_message(DEV, pose_at(0.5), 0)
    rec.message(incoming(t, m, d, T0 + MS), 0)   # not a frame: no bag yet
    assert list(root.incoming.iterdir()) == []
    rec.event(*event('stop', T0 + 10 * MS, frames=0), 0)
    (ack,) = rec.poll(1)
    assert isinstance(ack, Ack)
    assert (ack.payload['status'], ack.payload['reason']) == ('discarded', NO_FRAMES)
    assert list(root.incoming.iterdir()) == list(root.episodes_dir.iterdir()) == []
    assert root.load_index() == []


def test_a_take_the_bridge_sent_frames_of_but_none_arrived_is_rejected_saying_so(
        root: DataRoot) -> None:
    rec = Recorder(root, grace_ns=0)
    rec.event(*event('start', T0), 0)
    rec.event(*event('stop', T0 + 10 * MS, frames=3), 0)
    (ack,) = rec.poll(1)
    assert isinstance(ack, Ack) and ack.payload['status'] == 'rejected'
    assert ack.payload['reason'].startswith('0 of the 3 frames')
    assert list(root.incoming.iterdir()) == []


def test_a_flood_of_starts_without_frames_makes_no_directories(root: DataRoot) -> None:
    rec = Recorder(root, grace_ns=0)
    statuses = []
    for i in range(300):
        statuses += [a.payload['status'] for a in
                     rec.event(*event('start', T0 + i * MS, f'f{i}'), 0) if isinstance(a, Ack)]
    assert statuses == ['recording'] + ['discarded', 'recording'] * 299
    assert list(root.incoming.iterdir()) == list(root.episodes_dir.iterdir()) == []


def test_messages_before_the_first_frame_are_written_when_the_bag_is_created(
        root: DataRoot) -> None:
    rec = Recorder(root, grace_ns=0)
    rec.event(*event('start', T0), 0)
    msgs = frame(0, T0 + MS)
    (pose,) = [m for m in msgs if m.name == 'tcp_pose']
    others = [m for m in msgs if m is not pose]
    feed(rec, others, 0)                         # the rest of frame 0 comes before its pose
    assert others and list(root.incoming.iterdir()) == []
    rec.message(pose, 0)
    assert len(list(root.incoming.iterdir())) == 2   # the bag and its sidecar
    rec.event(*event('stop', T0 + 10 * MS, frames=1), 0)
    out = rec.poll(1)
    (saved,) = [o for o in out if isinstance(o, Saved)]
    assert saved.record.meta.status == 'complete'
    assert saved.record.meta.message_count == len(msgs) + 2   # + start and stop events


def test_messages_dropped_before_the_recorder_make_the_episode_incomplete(
        root: DataRoot) -> None:
    rec = Recorder(root, grace_ns=0)
    rec.event(*event('start', T0), 0)
    feed(rec, frame(0, T0 + MS), 0)
    assert rec.dropped(DEV, 2, T0 + 2 * MS, event=False) == []
    rec.event(*event('stop', T0 + 10 * MS, frames=1), 0)
    (saved,) = [o for o in rec.poll(1) if isinstance(o, Saved)]
    assert (saved.record.meta.status, saved.record.meta.reason) == (
        'incomplete', '2 messages were dropped before they could be recorded (a queue of the '
                      'writer was full)')


def test_a_dropped_episode_event_ends_the_open_episode(root: DataRoot) -> None:
    rec = Recorder(root)
    rec.event(*event('start', T0), 0)
    feed(rec, frame(0, T0 + MS), 0)
    out = rec.dropped(DEV, 1, T0 + 2 * MS, event=True)   # it may have been the stop
    (saved,) = [o for o in out if isinstance(o, Saved)]
    assert saved.record.meta.status == 'incomplete'
    assert 'episode event was dropped' in saved.record.meta.reason
    assert not rec.recording(DEV)


def test_a_stopped_episode_waits_for_its_device_s_queued_messages(root: DataRoot) -> None:
    rec = Recorder(root, grace_ns=10 * MS)
    rec.event(*event('start', T0), 0)
    feed(rec, frame(0, T0 + MS), 0)
    rec.event(*event('stop', T0 + 10 * MS), 0)
    assert rec.poll(20 * MS, queued={DEV}) == []
    assert rec.poll(20 * MS, queued={'other'}) != []


def test_saved_episodes_are_appended_to_the_index(root: DataRoot) -> None:
    rec = Recorder(root, grace_ns=0)
    inodes = set()
    for n in range(3):
        start = T0 + n * 10**9
        rec.event(*event('start', start, f'e{n}'), 0)
        feed(rec, frame(0, start + MS), 0)
        rec.event(*event('stop', start + 2 * MS, f'e{n}'), 0)
        assert [o for o in rec.poll(1) if isinstance(o, Saved)]
        inodes.add(root.index_path.stat().st_ino)
    assert len(inodes) == 1                      # appended in place, never replaced
    assert [m.client_episode for m in root.load_index()] == ['e0', 'e1', 'e2']
    written = root.index_path.read_text()
    root.rebuild_index()
    assert root.index_path.read_text() == written


def test_an_index_line_cut_short_by_a_crash_makes_the_index_stale(root: DataRoot) -> None:
    rec = Recorder(root, grace_ns=0)
    rec.event(*event('start', T0), 0)
    feed(rec, frame(0, T0 + MS), 0)
    rec.event(*event('stop', T0 + 2 * MS), 0)
    rec.poll(1)
    whole = root.index_path.read_text()
    root.index_path.write_text(whole + whole[: len(whole) // 2])   # a torn append
    assert [m.client_episode for m in root.load_index()] == ['e1']
    assert root.ensure_index() and root.index_path.read_text() == whole


def _msg(device: str, size: int, pub_ns: int = 0) -> Incoming:
    return Incoming(device, 'tcp_pose', f'/{device}/tcp_pose', 'geometry_msgs/msg/PoseStamped',
                    bytes(size), pub_ns)


def test_device_queues_serve_devices_in_turn() -> None:
    queues = DeviceQueues(max_per_device=1000, max_bytes=10**9)
    for i in range(500):
        queues.put(_msg('flood', 10, i), event=True)
    queues.put(_msg('phone', 10), event=True)
    served = [queues.get(0.0) for _ in range(3)]
    assert [s.device for s in served if s is not None] == ['flood', 'phone', 'flood']


def test_device_queues_bound_memory_at_the_flooder_s_expense() -> None:
    queues = DeviceQueues(max_per_device=100, max_bytes=1000)
    queues.put(_msg('phone', 100, 1), event=False)
    for i in range(200):
        queues.put(_msg('flood', 100, i), event=i == 150)
    assert queues.queued() == {'phone', 'flood'}
    got: dict[str, list[object]] = {'phone': [], 'flood': []}
    lost = {}
    while (s := queues.get(0.0)) is not None and s.device:
        if s.lost is not None:
            lost[s.device] = s.lost
        if s.entry is not None:
            got[s.device].append(s.entry)
        if not queues.queued():
            queues.close()
    assert len(got['phone']) == 1 and 'phone' not in lost
    assert len(got['flood']) == 9
    assert (lost['flood'].count, lost['flood'].event) == (191, True)
    assert queues.dropped == 191
