"""Episode bags on disk: atomic commit, discard, metadata, index, recovery, reading back."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from dataset_helpers import (
    bag_dirs,
    frame_messages,
    jpeg_of,
    line_episode,
    make_meta,
    pose_at,
    robot_base_message,
    validity_message,
    write_episode,
)
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader

from robopocket_ros.dataset import DataRoot, DatasetError, EpisodeReader, replay_trajectory
from robopocket_ros.dataset.cdr import verdicts_of_cdr
from robopocket_ros.domain.verdict import Level, Verdict
from robopocket_ros.msg_adapters.diagnostics import verdicts_to_array
from robopocket_ros.wire.decode import verdicts_of
from robopocket_ros.wire.topics import TCP_POSE, device_topic

DEV = 'pocket_left'
T0 = 1_700_000_000_000_000_000


@pytest.fixture
def root(tmp_path: Path) -> DataRoot:
    data = DataRoot(tmp_path / 'data')
    assert data.acquire().clean
    yield data
    data.release()


def test_finished_episode_is_moved_into_episodes_with_its_metadata(root: DataRoot) -> None:
    meta = make_meta('ep1', start_ns=T0, task='sort', user='ana', kind='correction',
                     model_version='v3', scene='s1', rig='rig_a', arm='left')
    verdicts = validity_message(DEV, [(0, T0, True), (1, T0 + 33_333_333, False)],
                                T0 + 50_000_000)
    msgs = [*line_episode(DEV, T0, 12), verdicts]
    record = write_episode(root, meta, msgs)
    assert record.path == root.root / 'episodes' / 'ep1'
    assert sorted(p.name for p in record.path.iterdir()) == ['ep1.mcap', 'metadata.yaml']
    assert list(root.incoming.iterdir()) == []
    got = EpisodeReader(record.path).meta
    assert (got.device, got.task, got.user, got.kind, got.model_version, got.scene) == (
        DEV, 'sort', 'ana', 'correction', 'v3', 's1')
    assert (got.rig, got.arm, got.client_episode, got.status) == (
        'rig_a', 'left', 'client-ep1', 'complete')
    assert (got.frames, got.checked_frames, got.invalid_frames) == (12, 2, 1)
    assert dict(got.invalid_reasons) == {'unreachable': 1}
    assert (got.start_ns, got.stop_ns, got.message_count) == (T0, T0 + 11 * 33_333_333,
                                                               12 * 3 + 1)


def test_discarded_episode_leaves_nothing_on_disk(root: DataRoot) -> None:
    writer = root.begin(make_meta('gone', start_ns=T0))
    for topic, msgtype, data, log in line_episode(DEV, T0, 5):
        writer.write(topic, msgtype, data, log)
    writer.abort()
    assert list(root.incoming.iterdir()) == []
    assert bag_dirs(root.root) == []
    assert root.load_index() == []


def test_bag_reads_back_with_rosbags_and_mcap_libraries(root: DataRoot) -> None:
    record = write_episode(root, make_meta('ep1', start_ns=T0), line_episode(DEV, T0, 7))
    with Reader(record.path) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {f'/{DEV}/camera/image/compressed': 7, f'/{DEV}/tcp_pose': 7,
                          f'/{DEV}/gripper': 7, '/tf': 7}   # /tf derived from the poses
        assert reader.storage.metadata.custom['robopocket.device'] == DEV
    xs = []
    with (record.path / 'ep1.mcap').open('rb') as handle:
        mcap = make_reader(handle, decoder_factories=[DecoderFactory()])
        (meta,) = list(mcap.iter_metadata())
        assert 'robopocket.device: pocket_left' in meta.metadata['serialized_metadata']
        for _, channel, _, msg in mcap.iter_decoded_messages(topics=[f'/{DEV}/tcp_pose']):
            assert channel.message_encoding == 'cdr'
            xs.append(round(msg.pose.position.x, 6))
    assert xs == [round(0.01 * i, 6) for i in range(7)]


def test_publisher_qos_is_recorded_as_offered_qos_profiles(root: DataRoot) -> None:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    zero = QosTime(0, 0)
    qos = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
              zero, zero, QosLiveliness.AUTOMATIC, zero, False)
    writer = root.begin(make_meta('ep1', start_ns=T0))
    topic, msgtype, data, log = robot_base_message(DEV, pose_at(0.5), T0)
    writer.write(topic, msgtype, data, log, [qos])
    record = writer.finish('complete', T0)
    with Reader(record.path) as reader:
        (conn,) = [c for c in reader.connections if c.topic == topic]
        assert conn.ext.offered_qos_profiles == [qos]


def test_index_rebuilt_from_bags_equals_written_index(root: DataRoot) -> None:
    for i, kind in enumerate(('demo', 'correction', 'demo')):
        write_episode(root, make_meta(f'ep{i}', start_ns=T0 + i * 10**9, kind=kind),
                      line_episode(DEV, T0 + i * 10**9, 3 + i, images=False))
    written = root.index_path.read_text()
    assert [json.loads(line)['episode_id'] for line in written.splitlines()] == [
        'ep0', 'ep1', 'ep2']
    root.index_path.unlink()
    root.rebuild_index()
    assert root.index_path.read_text() == written


def test_episodes_filter_by_kind_task_device_user_status_and_time(root: DataRoot) -> None:
    specs = [('a', 'demo', 'sort', DEV, 'ana'), ('b', 'correction', 'sort', DEV, 'bo'),
             ('c', 'demo', 'pour', 'pocket_right', 'ana')]
    for i, (name, kind, task, device, user) in enumerate(specs):
        write_episode(root, make_meta(name, device=device, start_ns=T0 + i, kind=kind,
                                      task=task, user=user),
                      line_episode(device, T0 + i, 2, images=False),
                      status='incomplete' if name == 'c' else 'complete')
    ids = lambda rs: [r.meta.episode_id for r in rs]  # noqa: E731
    assert ids(root.episodes(kind='demo')) == ['a', 'c']
    assert ids(root.episodes(task='sort', user='bo')) == ['b']
    assert ids(root.episodes(device='pocket_right')) == ['c']
    assert ids(root.episodes(status='incomplete')) == ['c']
    assert ids(root.episodes(since_ns=T0 + 1, until_ns=T0 + 2)) == ['b']


def test_second_writer_on_the_same_root_is_refused(root: DataRoot) -> None:
    with pytest.raises(DatasetError, match='another process'):
        DataRoot(root.root).acquire()


_CRASH_SCRIPT = textwrap.dedent('''
    import os, sys
    sys.path.insert(0, {test_dir!r})
    from dataset_helpers import line_episode, make_meta, write_episode
    from robopocket_ros.dataset import DataRoot
    root = DataRoot({root!r})
    root.acquire()
    write_episode(root, make_meta('whole', start_ns={t0}), line_episode('{dev}', {t0}, 10))
    writer = root.begin(make_meta('cut', start_ns={t0} + 10**9, task='sort'))
    msgs = line_episode('{dev}', {t0} + 10**9, 90)
    for topic, msgtype, data, log in msgs[:60 * 3]:
        writer.write(topic, msgtype, data, log)
    writer.flush()
    for topic, msgtype, data, log in msgs[60 * 3:]:
        writer.write(topic, msgtype, data, log)
    os._exit(9)  # dies mid-episode: no close, no footer, no rename
''')


def test_recovery_finalises_a_cut_off_bag_as_incomplete(tmp_path: Path) -> None:
    data = tmp_path / 'data'
    script = _CRASH_SCRIPT.format(test_dir=str(Path(__file__).parent), root=str(data),
                                  t0=T0, dev=DEV)
    proc = subprocess.run([sys.executable, '-c', script], env=dict(os.environ), timeout=60)
    assert proc.returncode == 9
    root = DataRoot(data)
    assert sorted(p.name for p in root.incoming.iterdir()) == ['cut', 'cut.json']
    report = root.acquire()
    try:
        assert [r.meta.episode_id for r in report.recovered] == ['cut']
        assert report.quarantined == []
        cut = report.recovered[0].meta
        assert (cut.status, cut.task) == ('incomplete', 'sort')
        assert cut.frames == 60  # what was flushed before the crash
        assert [m.episode_id for m in root.load_index()] == ['whole', 'cut']
        assert EpisodeReader(root.episode('whole').path).meta.frames == 10
        with EpisodeReader(root.episode('cut').path) as reader:
            frames = reader.frames()
        assert len(frames) == cut.frames
        assert [f.stamp_ns for f in frames] == [T0 + 10**9 + i * 33_333_333
                                                for i in range(cut.frames)]
        assert list(root.incoming.iterdir()) == []
    finally:
        root.release()


def test_recovery_quarantines_an_unreadable_bag_and_reports_it(tmp_path: Path) -> None:
    root = DataRoot(tmp_path / 'data')
    root.incoming.mkdir(parents=True)
    bad = root.incoming / 'junk'
    bad.mkdir()
    (bad / 'junk.mcap').write_bytes(b'not an mcap file at all')
    (root.incoming / 'junk.json').write_text(json.dumps(make_meta('junk').to_dict()))
    report = root.acquire()
    try:
        ((episode_id, where, reason),) = report.quarantined
        assert episode_id == 'junk'
        assert where == root.quarantine / 'junk'
        assert 'no readable message' in reason
        assert sorted(p.name for p in where.iterdir()) == ['REASON.txt', 'bag', 'start.json']
        assert (where / 'bag' / 'junk.mcap').read_bytes() == b'not an mcap file at all'
        assert list(root.incoming.iterdir()) == []
        assert root.load_index() == []
    finally:
        root.release()


def test_stale_index_is_rebuilt_on_acquire(tmp_path: Path) -> None:
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    write_episode(root, make_meta('ep1', start_ns=T0), line_episode(DEV, T0, 2, images=False))
    root.release()
    root.index_path.write_text('')  # as if the process died between rename and index write
    root.acquire()
    try:
        assert [json.loads(x)['episode_id'] for x in root.index_path.read_text().splitlines()] \
            == ['ep1']
    finally:
        root.release()


def test_an_index_that_lags_the_bags_reads_only_the_bags_it_does_not_list(
        root: DataRoot) -> None:
    """A commit between its bag's move and its index line (or a crash there) costs one bag
    read, not a scan of the root: the writer's status timer reads the index while the disk
    thread commits, and a full scan there once starved the recorder for 11 s."""
    for i in range(3):
        start = T0 + i * 10**9
        write_episode(root, make_meta(f'ep{i}', start_ns=start, user='ana'),
                      line_episode(DEV, start, 2, images=False))
    lines = root.index_path.read_text().splitlines()
    root.index_path.write_text('\n'.join(lines[:2]) + '\n')           # ep2's line not yet written
    listed = root.episodes_dir / 'ep0' / 'metadata.yaml'
    listed.write_text(listed.read_text().replace('user: ana', 'user: bob'))
    metas = root.load_index()
    assert [m.episode_id for m in metas] == ['ep0', 'ep1', 'ep2']
    assert [m.user for m in metas] == ['ana', 'ana', 'ana']    # ep0 as listed, not re-read
    import shutil
    shutil.rmtree(root.episodes_dir / 'ep1')                  # a bag gone: its line is ignored
    assert [m.episode_id for m in root.load_index()] == ['ep0', 'ep2']


def test_frames_align_gripper_image_extras_and_validity(root: DataRoot) -> None:
    period = 33_333_333
    msgs = []
    for i in range(6):
        stamp = T0 + i * period
        msgs += frame_messages(DEV, stamp, pose_at(0.01 * i), 0.002 * i,
                               jpeg_of(10 * i) if i % 2 == 0 else None,
                               {'force': [float(i), -float(i)]}, log_ns=stamp + 500_000)
    msgs.append(validity_message(DEV, [(i, T0 + i * period, i != 3) for i in range(6)],
                                 T0 + 10**9))
    msgs.append(robot_base_message(DEV, pose_at(0.4, 0.1), T0))
    record = write_episode(root, make_meta('ep1', start_ns=T0), msgs)
    with EpisodeReader(record) as reader:
        frames = reader.frames()
        base = reader.robot_base()
    assert [f.stamp_ns for f in frames] == [T0 + i * period for i in range(6)]
    assert [f.gripper_width for f in frames] == pytest.approx([0.002 * i for i in range(6)])
    assert [f.tcp_pose[0, 3] for f in frames] == pytest.approx([0.01 * i for i in range(6)])
    assert [f.jpeg == jpeg_of(10 * (i - i % 2)) for i, f in enumerate(frames)] == [True] * 6
    assert [f.extras['force'].tolist() for f in frames] == [[i, -i] for i in range(6)]
    assert [f.valid for f in frames] == [True, True, True, False, True, True]
    assert [f.seq for f in frames] == list(range(6))
    assert base is not None and base[:3, 3] == pytest.approx([0.4, 0.1, 0.3])


def test_extras_are_attached_by_stamp_not_by_log_time(root: DataRoot) -> None:
    period = 33_333_333
    msgs = []
    for i in range(4):
        stamp = T0 + i * period
        # under load the extras of frame i are logged after the pose of frame i + 1
        msgs += frame_messages(DEV, stamp, pose_at(0.01 * i), 0.01, None, None)
        msgs += [(topic, msgtype, data, stamp + period + 1_000_000) for topic, msgtype, data, _
                 in frame_messages(DEV, stamp, pose_at(0.0), 0.0, None, {'force': [float(i)]})
                 if topic.endswith('/extras/force')]
    record = write_episode(root, make_meta('ep1', start_ns=T0), msgs)
    with EpisodeReader(record) as reader:
        frames = reader.frames()
    assert [f.extras['force'].tolist() for f in frames] == [[0.0], [1.0], [2.0], [3.0]]


def test_unstamped_float32_array_extras_are_refused_with_the_topic(root: DataRoot) -> None:
    from std_msgs.msg import Float32MultiArray

    msgs = frame_messages(DEV, T0, pose_at(0.0), 0.01)
    msgs.append((f'/{DEV}/extras/force', 'std_msgs/msg/Float32MultiArray',
                 serialize_message(Float32MultiArray(data=[1.0])), T0))
    record = write_episode(root, make_meta('ep1', start_ns=T0), msgs)
    with EpisodeReader(record) as reader, pytest.raises(
            DatasetError, match=r'/pocket_left/extras/force is recorded as std_msgs/msg/'
                                r'Float32MultiArray, not sensor_msgs/msg/JointState'):
        reader.frames()


def test_a_malformed_extras_message_is_skipped_with_a_warning_as_the_live_nodes_skip_it(
        root: DataRoot, caplog: pytest.LogCaptureFixture) -> None:
    from sensor_msgs.msg import JointState

    msgs = frame_messages(DEV, T0, pose_at(0.0), 0.01)
    bad = JointState(name=['force.0', 'force.1'], position=[1.0])
    msgs.append((f'/{DEV}/extras/force', 'sensor_msgs/msg/JointState',
                 serialize_message(bad), T0))
    record = write_episode(root, make_meta('ep1', start_ns=T0), msgs)
    with EpisodeReader(record) as reader:
        frames = reader.frames()
    assert [(f.stamp_ns, dict(f.extras)) for f in frames] == [(T0, {})]
    assert 'has 2 names but 1 positions' in caplog.text


def test_core_verdict_parsing_agrees_with_msg_adapters() -> None:
    verdicts = [Verdict(DEV, 7, T0, False, Level.ERROR, ('unreachable', 'jump')),
                Verdict(DEV, 8, T0 + 1, True, Level.WARN, ('limited',)),
                Verdict(DEV, 9, T0 + 2, True, Level.OK)]
    data = serialize_message(verdicts_to_array(verdicts, T0))
    from diagnostic_msgs.msg import DiagnosticArray

    ros_side = verdicts_of(deserialize_message(data, DiagnosticArray))
    core_side = verdicts_of_cdr(data)
    strip = lambda vs: [(v.device, v.seq, v.stamp_ns, v.valid, v.level, v.reasons)  # noqa: E731
                        for v in vs]
    assert strip(core_side) == strip(ros_side) == strip(verdicts)


def test_replay_trajectory_downsamples_to_dt_with_validity(root: DataRoot) -> None:
    msgs = line_episode(DEV, T0, 10, images=False)
    msgs.append(validity_message(DEV, [(3, T0 + 3 * 33_333_333, False)], T0 + 10**9))
    record = write_episode(root, make_meta('ep1', start_ns=T0), msgs)
    with EpisodeReader(record) as reader:
        replay = replay_trajectory('ep1', reader.frames(images=False), dt=0.1)
    # ticks at 0, 100, 200, 300 ms hold frames 0, 3, 6, 9 (frame 3 is at 99.99 ms)
    assert [p[0] for p in replay['poses']] == pytest.approx([0.0, 0.03, 0.06, 0.09])
    assert replay['gripper'] == pytest.approx([0.0, 0.003, 0.006, 0.009])
    assert replay['valid'] == [True, False, True, True]
    assert replay['poses'][0][3:] == [0.0, 0.0, 0.0, 1.0]
    assert (replay['episode'], replay['dt']) == ('ep1', 0.1)
    assert np.isfinite(np.array(replay['poses'])).all()


def test_bad_episode_id_is_refused_with_the_rule() -> None:
    with pytest.raises(DatasetError, match='safe directory name'):
        make_meta('../escape')


def test_frame_topic_counts_only_the_episode_device(root: DataRoot) -> None:
    record = write_episode(root, make_meta('ep1', start_ns=T0),
                           line_episode(DEV, T0, 4, images=False)
                           + line_episode('pocket_right', T0, 3, images=False))
    assert record.meta.frames == 4
    with EpisodeReader(record) as reader:
        assert reader.topics()[device_topic(DEV, TCP_POSE)] == ('geometry_msgs/msg/PoseStamped',
                                                                4)


def test_episodes_cli_lists_filters_and_rebuilds_the_index(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from robopocket_ros.cli import build_parser

    data = DataRoot(tmp_path / 'data')
    data.acquire()
    write_episode(data, make_meta('a', start_ns=T0, kind='demo', task='sort'),
                  line_episode(DEV, T0, 3, images=False))
    write_episode(data, make_meta('b', start_ns=T0 + 1, kind='correction', task='sort'),
                  line_episode(DEV, T0 + 1, 2, images=False))
    data.release()

    def run(*argv: str) -> int:
        args = build_parser().parse_args(['episodes', *argv, '--data-root', str(data.root)])
        return int(args._run(args))

    assert run('--kind', 'correction', '--json') == 0
    (line,) = capsys.readouterr().out.splitlines()
    assert (json.loads(line)['episode_id'], json.loads(line)['frames']) == ('b', 2)
    data.index_path.unlink()
    assert run('rebuild-index') == 0
    assert capsys.readouterr().out.startswith('indexed 2 episode(s)')
    assert [m.episode_id for m in data.load_index()] == ['a', 'b']
