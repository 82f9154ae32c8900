"""TF in every episode bag (/tf, /tf_static), the camera extrinsic topic, /robot_description,
the virtual robot's link TF and the Foxglove layout (config/foxglove-layout.json).

Takes recorded through the real bridge, writer and validator over a real WebSocket and DDS,
read back with `mcap` and Foxglove's ROS 2 decoder.
"""

from __future__ import annotations

import asyncio
import importlib.util
import json
import logging
import shutil
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bridge_rig import CAMERA, JPEG, TCP_IN_CAMERA, TOKEN, Collector, phone, running_bridge
from conftest import free_port, spin_until, wait_until
from dataset_helpers import (
    bag_dirs,
    frame_messages,
    line_episode,
    make_meta,
    pose_at,
    robot_base_message,
)
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rosbags.interfaces import QosDurability
from rosbags.rosbag2 import Reader
from std_msgs.msg import String
from writer_rig import writer_node

from robopocket_ros.dataset import DataRoot, EpisodeReader
from robopocket_ros.dataset.cdr import TYPESTORE, deserialize
from robopocket_ros.dataset.recording.recorder import Incoming, Recorder, Saved
from robopocket_ros.dataset.recording.tf import EpisodeTf, pose_tf_bytes
from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.foresight.project import camera_optical_pose
from robopocket_ros.geometry import (
    arkit_to_world,
    invert,
    matrix_from_pose7,
    matrix_to_pose7,
    optical_in_tcp,
    rotation_angle,
    world_to_arkit,
)
from robopocket_ros.kinematics import RobotModel
from robopocket_ros.msg_adapters.gripper import joints_to_msg
from robopocket_ros.msg_adapters.pose import pose_stamped_to_msg
from robopocket_ros.msg_adapters.transform import pose_to_transform_msg, transform_stamped_from_msg
from robopocket_ros.nodes.dataset_writer import is_recorded
from robopocket_ros.nodes.kit.live_tf import live_tf
from robopocket_ros.nodes.kit.qos import LATCHED
from robopocket_ros.nodes.validator import ValidatorNode
from robopocket_ros.phone import PhoneClient
from robopocket_ros.protocol import Pose7
from robopocket_ros.util.paths import config_file
from robopocket_ros.validator.defaults import RIZON4_HOME
from robopocket_ros.wire import topics
from robopocket_ros.wire.decode import recorded_verdicts, verdicts_of

DEV = 'pocket_left'
T0 = 1_765_000_000_000_000_000
FRAMES = 15
ROBOT_BASE_ARKIT: Pose7 = (0.2, -0.1, -0.6, 0.0, 0.38268343, 0.0, 0.92387953)
TCP = topics.device_topic(DEV, topics.TCP_POSE)
BASE = topics.device_topic(DEV, topics.ROBOT_BASE)
EXTRINSIC = topics.device_topic(DEV, topics.CAMERA_EXTRINSIC)
JOINTS = topics.device_topic(DEV, topics.JOINT_STATES)
VALIDITY = topics.device_topic(DEV, topics.VALIDITY)
URDF = config_file('rizon4_robotiq.urdf').read_text('utf8')
ARM = [f'joint{i}' for i in range(1, 8)]
LAYOUT = Path(__file__).resolve().parents[1] / 'config' / 'foxglove-layout.json'


def _camera_pose(i: int) -> Pose7:
    return (0.01 * i, 0.02, -0.03 * i, 0.0, 0.0871557, 0.0, 0.9961947)


def _matrix(transform: Any) -> np.ndarray:
    t, q = transform.translation, transform.rotation
    return matrix_from_pose7([t.x, t.y, t.z, q.x, q.y, q.z, q.w])


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _decoded(mcap_path: Path) -> dict[str, list[tuple[int, Any]]]:
    """``topic -> [(log_time, decoded message)]`` with Foxglove's ROS 2 decoder."""
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with mcap_path.open('rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages():
            out[channel.topic].append((message.log_time, decoded))
    return out


def _record_one_take(ros_context: Context, executor: SingleThreadedExecutor, data: Path,
                     ) -> tuple[str, list[TransformStamped]]:
    """A take of FRAMES frames after the phone placed the robot; returns the ack status and
    the extrinsic a subscriber that joined after the take got."""
    port = free_port()
    writer = writer_node(ros_context, data)
    executor.add_node(writer)
    collector = Collector(ros_context, executor)
    try:
        with running_bridge(ros_context, executor, port):
            async def go() -> str:
                p = phone(port, device=DEV)
                await p.connect()
                await p.send_robot_base(ROBOT_BASE_ARKIT)
                await asyncio.to_thread(wait_until, lambda: writer.ready_for(
                    DEV, (topics.EPISODE, topics.TCP_POSE, topics.ROBOT_BASE,
                          topics.CAMERA_EXTRINSIC)), 20.0, 'writer subscribed')
                episode = await p.start_episode(task='tf')
                await asyncio.wait_for(p.episode_ack.get(), 10)
                for i in range(FRAMES):
                    await p.send_frame(_camera_pose(i), gripper_width=0.01)
                    await asyncio.sleep(0.01)
                await p.stop_episode(episode)
                ack = await asyncio.wait_for(p.episode_ack.get(), 10)
                await p.close()
                return str(ack.status)

            status = asyncio.run(go())
            late = collector.watch(EXTRINSIC, TransformStamped, latched=True)
            wait_until(lambda: bool(late), 10, 'the latched extrinsic')
    finally:
        writer.destroy_node()
    return status, late


def test_an_episode_bag_carries_tf_per_pose_and_the_static_transforms(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data = tmp_path / 'data'
    status, late = _record_one_take(ros_context, executor, data)
    assert status == 'saved'
    (name,) = bag_dirs(data)
    bag = data / 'episodes' / name
    msgs = _decoded(bag / f'{name}.mcap')

    # /tf: one transform per tcp_pose, equal to it, same stamp and log time
    poses, tfs = msgs[TCP], msgs[topics.TF]
    assert len(poses) == len(tfs) == FRAMES
    for (pose_log, pose), (tf_log, tf) in zip(poses, tfs, strict=True):
        (tr,) = tf.transforms
        assert tf_log == pose_log
        assert _stamp(tr.header) == _stamp(pose.header)
        assert (tr.header.frame_id, tr.child_frame_id) == ('world', f'{DEV}/tcp')
        p, q = pose.pose.position, pose.pose.orientation
        t, r = tr.transform.translation, tr.transform.rotation
        assert (t.x, t.y, t.z, r.x, r.y, r.z, r.w) == (p.x, p.y, p.z, q.x, q.y, q.z, q.w)

    # /tf_static: tcp → camera_optical from the hello, world → robot_base from the phone
    statics = msgs[topics.TF_STATIC]
    assert statics and statics[0][0] <= tfs[0][0]
    last = {tr.child_frame_id: tr for tr in statics[-1][1].transforms}
    assert set(last) == {f'{DEV}/camera_optical', f'{DEV}/robot_base'}
    camera, base = last[f'{DEV}/camera_optical'], last[f'{DEV}/robot_base']
    tcp_world = matrix_from_pose7([*(getattr(poses[0][1].pose.position, a) for a in 'xyz'),
                                   *(getattr(poses[0][1].pose.orientation, a)
                                     for a in 'xyzw')])
    expected = invert(tcp_world) @ camera_optical_pose(tcp_world,
                                                       matrix_from_pose7(TCP_IN_CAMERA))
    assert camera.header.frame_id == f'{DEV}/tcp'
    np.testing.assert_allclose(_matrix(camera.transform), expected, atol=1e-9)
    assert base.header.frame_id == 'world'
    np.testing.assert_allclose(_matrix(base.transform),
                               arkit_to_world(matrix_from_pose7(ROBOT_BASE_ARKIT)), atol=1e-6)
    ((_, recorded_base),) = msgs[BASE]
    assert _stamp(base.header) == _stamp(recorded_base.header)

    # the bridge latches the extrinsic: a subscriber that joins late gets it
    matrix, _, parent, child = transform_stamped_from_msg(late[-1])
    assert (parent, child) == (f'{DEV}/tcp', f'{DEV}/camera_optical')
    np.testing.assert_allclose(matrix, expected, atol=1e-9)
    assert len(msgs[EXTRINSIC]) == 1

    with Reader(bag) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert [q.durability for q in qos[topics.TF_STATIC]] == [QosDurability.TRANSIENT_LOCAL]
    assert [q.durability for q in qos[topics.TF]] == [QosDurability.VOLATILE]
    with EpisodeReader(bag) as episode:       # readers see the recorded topics as before
        assert len(episode.frames()) == FRAMES
        assert episode.robot_base() is not None
        meta = episode.meta
    assert meta.message_count == sum(n for t, n in counts.items()
                                     if t not in (topics.TF, topics.TF_STATIC))


def test_static_tf_is_written_again_only_when_a_transform_changes() -> None:
    tf = EpisodeTf([DEV])
    first = robot_base_message(DEV, matrix_from_pose7([0.5, 0, 0, 0, 0, 0, 1]), 10)
    moved = robot_base_message(DEV, matrix_from_pose7([0.6, 0, 0, 0, 0, 0, 1]), 20)
    assert tf.derive(*first[:3]) is not None
    assert tf.derive(*first[:3]) is None                 # the same one delivered again
    again = tf.derive(*moved[:3])
    assert again is not None and again.topic == topics.TF_STATIC
    assert tf.derive('/pocket_right/robot_base', *first[1:3]) is None  # not its device


def test_recovery_derives_the_tf_again_without_duplicates(tmp_path: Path) -> None:
    t0 = 1_700_000_000_000_000_000
    root = DataRoot(tmp_path / 'crashed')
    root.acquire()
    writer = root.begin(make_meta('cut', start_ns=t0))
    writer.write(*robot_base_message(DEV, matrix_from_pose7([0.5, 0, 0, 0, 0, 0, 1]), t0))
    writer.write(topics.ROBOT_DESCRIPTION, 'std_msgs/msg/String', _string(URDF), t0)
    for topic, msgtype, payload, log in line_episode(DEV, t0, 8, images=False):
        writer.write(topic, msgtype, payload, log)
        if topic == TCP:
            writer.write(JOINTS, 'sensor_msgs/msg/JointState',
                         _joints(ARM, RIZON4_HOME, log), log + 1)
    writer.flush()
    # What a crash leaves: the flushed bag and its sidecar in .incoming/ of a root.
    fresh = DataRoot(tmp_path / 'data')
    shutil.copytree(root.incoming, fresh.incoming)
    writer.abort()
    root.release()
    report = fresh.acquire()
    try:
        (record,) = report.recovered
        with Reader(record.path) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
    finally:
        fresh.release()
    # 8 TCP and 8 link /tf; /tf_static after robot_base and again after the URDF
    assert (counts[topics.TF], counts[topics.TF_STATIC]) == (16, 2)
    assert counts[topics.ROBOT_DESCRIPTION] == 1
    assert record.meta.frames == 8


def test_the_validator_latches_the_robot_description(
        ros_context: Context, executor: SingleThreadedExecutor) -> None:
    validator = ValidatorNode(context=ros_context)
    executor.add_node(validator)
    executor.spin_once(timeout_sec=0.2)                  # it published before anyone joined
    listener = Node('description_listener', context=ros_context)
    executor.add_node(listener)
    got: list[str] = []
    listener.create_subscription(String, topics.ROBOT_DESCRIPTION,
                                 lambda m: got.append(m.data), LATCHED)
    spin_until(executor, lambda: bool(got), 10.0, '/robot_description')
    assert got == [config_file('rizon4_robotiq.urdf').read_text('utf8')]


def test_live_tf_converts_the_pose_as_the_bag_does_and_is_off_without_tf2_msgs(
        ros_context: Context) -> None:
    pose = matrix_from_pose7([0.1, -0.2, 0.3, 0.0, 0.0, 0.38268343, 0.92387953])
    msg = pose_stamped_to_msg(pose, 1_700_000_000_123_456_789, 'world')
    matrix, stamp, parent, child = transform_stamped_from_msg(
        pose_to_transform_msg(msg, f'{DEV}/tcp'))
    assert (stamp, parent, child) == (1_700_000_000_123_456_789, 'world', f'{DEV}/tcp')
    np.testing.assert_allclose(matrix, pose, atol=1e-12)
    if importlib.util.find_spec('tf2_msgs') is not None:
        pytest.skip('tf2_msgs imports here: live TF is on')
    node = Node('live_tf_probe', context=ros_context)
    assert live_tf(node) is None
    assert node.count_publishers(topics.TF) == 0


def test_the_bridge_publishes_the_extrinsic_again_only_when_a_hello_changes_it(
        ros_context: Context, executor: SingleThreadedExecutor) -> None:
    port = free_port()
    collector = Collector(ros_context, executor)
    got = collector.watch(EXTRINSIC, TransformStamped)
    longer: Pose7 = (0.0, -0.05, -0.2, 0.0, 0.0, 0.0, 1.0)
    with running_bridge(ros_context, executor, port):
        async def session(tcp_in_camera: Pose7, expect: int) -> None:
            p = PhoneClient(f'ws://127.0.0.1:{port}/v1', TOKEN, DEV, CAMERA, tcp_in_camera)
            await p.connect()
            await asyncio.to_thread(wait_until, lambda: len(got) >= expect, 10.0,
                                    f'{expect} extrinsic messages')
            await p.close()

        async def go() -> None:
            await session(TCP_IN_CAMERA, 1)
            await session(TCP_IN_CAMERA, 1)
            await session(longer, 2)

        asyncio.run(go())
    assert len(got) == 2     # a repeated hello published nothing: the 2nd is the new one
    first, second = (transform_stamped_from_msg(m)[0] for m in got)
    np.testing.assert_allclose(first, optical_in_tcp(matrix_from_pose7(TCP_IN_CAMERA)))
    np.testing.assert_allclose(second, optical_in_tcp(matrix_from_pose7(longer)))


# -- the virtual robot: /robot_description and link TF ----------------------------------------


def _tcp_camera_pose(base: np.ndarray, model: RobotModel, q: np.ndarray) -> Pose7:
    """The ARKit camera pose that puts the TCP at ``base · fk(q)`` (the bridge's inverse)."""
    tcp_world = base @ model.fk(q)
    camera = world_to_arkit(tcp_world) @ invert(matrix_from_pose7(TCP_IN_CAMERA))
    pose = matrix_to_pose7(camera).tolist()
    return (pose[0], pose[1], pose[2], pose[3], pose[4], pose[5], pose[6])


def _layout_topics() -> set[str]:
    """Every topic config/foxglove-layout.json names (keys or values starting with '/'; a
    message path such as ``/x/gripper.position[0]`` names its topic ``/x/gripper``)."""
    found: set[str] = set()

    def walk(node: Any) -> None:
        items = node.items() if isinstance(node, dict) else enumerate(node) \
            if isinstance(node, list) else ()
        for key, value in items:
            for text in (key, value):
                if isinstance(text, str) and text.startswith('/'):
                    found.add(text.split('.')[0])
            walk(value)

    walk(json.loads(LAYOUT.read_text('utf8')))
    return found


def _chain(frames: dict[str, tuple[str, np.ndarray]], child: str, root: str) -> np.ndarray:
    """``child``'s pose in ``root`` composed through the TF tree ``child → (parent, pose)``."""
    pose = np.eye(4)
    while child != root:
        parent, local = frames[child]
        pose, child = local @ pose, parent
    return pose


def test_a_take_with_the_validator_records_the_robot_its_link_tf_and_the_layout_topics(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data, port = tmp_path / 'data', free_port()
    model = RobotModel(config_file('rizon4_robotiq.urdf'))
    base = arkit_to_world(matrix_from_pose7(ROBOT_BASE_ARKIT))
    validator = ValidatorNode(context=ros_context, parameter_overrides=[
        Parameter('discovery_period_s', value=0.1)])
    writer = writer_node(ros_context, data)
    executor.add_node(validator)
    executor.add_node(writer)
    collector = Collector(ros_context, executor)
    verdicts = collector.watch(VALIDITY, DiagnosticArray)
    k = 0

    async def frame(p: Any) -> None:
        nonlocal k
        q = np.array(RIZON4_HOME)
        q[0] += 0.004 * k
        k += 1
        await p.send_frame(_tcp_camera_pose(base, model, q), gripper_width=0.02 + 0.001 * k,
                           image=JPEG, features=200)
        await asyncio.sleep(0.02)

    try:
        with running_bridge(ros_context, executor, port):
            async def go() -> str:
                p = phone(port, device=DEV)
                await p.connect()
                await p.send_robot_base(ROBOT_BASE_ARKIT)
                await asyncio.to_thread(wait_until, lambda: writer.has_robot_description
                                        and writer.ready_for(DEV, (
                                            topics.EPISODE, topics.TCP_POSE, topics.ROBOT_BASE,
                                            topics.JOINT_STATES, topics.VALIDITY)),
                                        20.0, 'writer subscribed to the validator too')
                while not any(v.valid for m in list(verdicts) for v in verdicts_of(m)):
                    await frame(p)            # until the validator checks frames (not recorded)
                episode = await p.start_episode(task='robot')
                await asyncio.wait_for(p.episode_ack.get(), 10)
                for _ in range(FRAMES):
                    await frame(p)
                await p.stop_episode(episode)
                ack = await asyncio.wait_for(p.episode_ack.get(), 10)
                await p.close()
                return str(ack.status)

            assert asyncio.run(go()) == 'saved'
    finally:
        writer.destroy_node()
        validator.destroy_node()
    (name,) = bag_dirs(data)
    bag = data / 'episodes' / name
    msgs = _decoded(bag / f'{name}.mcap')

    # /robot_description: the validator's URDF, latched, written at the episode's start
    ((description_log, description),) = msgs[topics.ROBOT_DESCRIPTION]
    assert description.data == URDF
    assert description_log <= msgs[TCP][0][0]
    with Reader(bag) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert [q.durability for q in qos[topics.ROBOT_DESCRIPTION]] == [
        QosDurability.TRANSIENT_LOCAL]

    # /tf_static: robot_base → robot/base_link (identity) and the fixed links
    static = {tr.child_frame_id: tr for tr in msgs[topics.TF_STATIC][-1][1].transforms}
    root = static[f'{DEV}/robot/base_link']
    assert root.header.frame_id == f'{DEV}/robot_base'
    np.testing.assert_allclose(_matrix(root.transform), np.eye(4), atol=1e-12)
    assert {f'{DEV}/robot/flange', f'{DEV}/robot/tcp'} <= set(static)

    # one link /tf per joint_states, same stamp and log time; the TCP link is FK(joints)
    links = {log: tf for log, tf in msgs[topics.TF]
             if tf.transforms[0].child_frame_id.startswith(f'{DEV}/robot/')}
    joint_states = msgs[JOINTS]
    assert joint_states and len(links) == len(joint_states)
    tcp_poses = {_stamp(pose.header): _matrix_of_pose(pose) for _, pose in msgs[TCP]}
    valid = {v.stamp_ns for _, m in msgs[VALIDITY] for v in recorded_verdicts(m) if v.valid}
    tree = {child: (tr.header.frame_id, _matrix(tr.transform)) for child, tr in static.items()}
    compared = 0
    for log, joints in joint_states:
        tf = links[log]
        assert {_stamp(tr.header) for tr in tf.transforms} == {_stamp(joints.header)}
        assert len(tf.transforms) == 7
        frames = {**tree, **{tr.child_frame_id: (tr.header.frame_id, _matrix(tr.transform))
                             for tr in tf.transforms}}
        tcp = _chain(frames, f'{DEV}/robot/tcp', 'world')
        assert list(joints.name) == ARM
        expected = _chain(tree, f'{DEV}/robot_base', 'world') @ model.fk(joints.position)
        np.testing.assert_allclose(tcp, expected, atol=1e-6)
        stamp = _stamp(joints.header)
        if stamp in valid:
            compared += 1
            recorded = tcp_poses[stamp]
            assert np.linalg.norm(tcp[:3, 3] - recorded[:3, 3]) < 0.005   # IK tolerances
            assert float(rotation_angle(tcp[:3, :3], recorded[:3, :3])) < 0.035
    assert compared >= FRAMES // 2

    # every topic the Foxglove layout names is in the bag (foresight: inference's, recorded)
    named = _layout_topics()
    assert topics.ROBOT_DESCRIPTION in named and VALIDITY in named
    assert named - set(msgs) == {topics.device_topic(DEV, topics.FORESIGHT_MARKERS)}
    assert is_recorded(topics.FORESIGHT_MARKERS)


def _matrix_of_pose(pose: Any) -> np.ndarray:
    p, q = pose.pose.position, pose.pose.orientation
    return matrix_from_pose7([p.x, p.y, p.z, q.x, q.y, q.z, q.w])


def _joints(names: list[str], q: Any, stamp: int) -> bytes:
    return bytes(serialize_message(joints_to_msg(names, q, stamp)))


def _string(text: str) -> bytes:
    return bytes(serialize_message(String(data=text)))


def test_link_tf_needs_the_urdf_follows_its_changes_and_skips_unknown_joints(
        caplog: pytest.LogCaptureFixture) -> None:
    tf = EpisodeTf([DEV])
    js = 'sensor_msgs/msg/JointState'
    assert tf.derive(JOINTS, js, _joints(ARM, RIZON4_HOME, 5)) is None     # no URDF yet
    static = tf.derive(topics.ROBOT_DESCRIPTION, 'std_msgs/msg/String', _string(URDF))
    assert static is not None and static.topic == topics.TF_STATIC
    assert tf.derive(topics.ROBOT_DESCRIPTION, 'std_msgs/msg/String',
                     _string(URDF)) is None                         # the same one again
    moved = tf.derive(JOINTS, js, _joints(ARM, RIZON4_HOME, 7))
    assert moved is not None and moved.topic == topics.TF
    transforms = deserialize(moved.data, 'tf2_msgs/msg/TFMessage').transforms
    assert [t.child_frame_id for t in transforms] == [f'{DEV}/robot/link{i}' for i in range(1, 8)]
    assert transforms[0].header.frame_id == f'{DEV}/robot/base_link'

    with caplog.at_level(logging.WARNING, logger='robopocket_ros.dataset.recording.tf'):
        for stamp in (8, 9):                                     # a name the URDF lacks
            assert tf.derive(JOINTS, js, _joints([*ARM[:6], 'elbow'], RIZON4_HOME, stamp)) \
                is None
    assert len([r for r in caplog.records if 'elbow' in r.getMessage()]) == 1

    longer = URDF.replace('<origin xyz="0 0 0.2"', '<origin xyz="0 0 0.25"', 1)
    assert longer != URDF
    changed = tf.derive(topics.ROBOT_DESCRIPTION, 'std_msgs/msg/String', _string(longer))
    assert changed is not None
    tcp = {t.child_frame_id: t for t in
           deserialize(changed.data, 'tf2_msgs/msg/TFMessage').transforms}[f'{DEV}/robot/tcp']
    assert tcp.transform.translation.z == pytest.approx(0.25)
    with caplog.at_level(logging.WARNING, logger='robopocket_ros.dataset.recording.tf'):
        broken = tf.derive(topics.ROBOT_DESCRIPTION, 'std_msgs/msg/String',
                           _string('<robot'))
    assert broken is not None                                     # the robot's statics go
    assert deserialize(broken.data, 'tf2_msgs/msg/TFMessage').transforms == []
    assert tf.derive(JOINTS, js, _joints(ARM, RIZON4_HOME, 10)) is None


def test_the_recorder_writes_the_description_at_each_start_and_again_when_it_changes(
        tmp_path: Path) -> None:
    t0, ms = 1_700_000_000_000_000_000, 1_000_000
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    try:
        rec = Recorder(root, grace_ns=0)
        assert rec.robot_description(_string(URDF), t0 - 10 * ms, 0) == []

        def start(episode: str, at: int) -> None:
            event = EpisodeEvent(action='start', episode=episode, device=DEV, stamp_ns=at)
            rec.event(event, Incoming(DEV, topics.EPISODE, f'/{DEV}/episode',
                                      'std_msgs/msg/String',
                                      _string(event.to_json()), at), 0)

        def stop(episode: str, at: int) -> list[Any]:
            event = EpisodeEvent(action='stop', episode=episode, device=DEV, stamp_ns=at)
            rec.event(event, Incoming(DEV, topics.EPISODE, f'/{DEV}/episode',
                                      'std_msgs/msg/String',
                                      _string(event.to_json()), at), 0)
            return [o for o in rec.poll(1) if isinstance(o, Saved)]

        def frame(i: int, at: int) -> None:
            for topic, msgtype, payload, _ in frame_messages(DEV, at, pose_at(0.01 * i), 0.01):
                name = topics.split_device_topic(topic)
                assert name is not None
                rec.message(Incoming(DEV, name[1], topic, msgtype, payload, at), 0)

        start('e1', t0)
        frame(0, t0 + ms)
        rec.robot_description(_string(URDF), t0 + 2 * ms, 0)        # the same: nothing
        longer = URDF.replace('<origin xyz="0 0 0.2"', '<origin xyz="0 0 0.25"', 1)
        rec.robot_description(_string(longer), t0 + 3 * ms, 0)      # changed: recorded
        frame(1, t0 + 4 * ms)
        (first,) = stop('e1', t0 + 5 * ms)
        start('e2', t0 + 10 * ms)
        frame(2, t0 + 11 * ms)
        (second,) = stop('e2', t0 + 12 * ms)
    finally:
        root.release()
    for saved, expected in ((first, [URDF, longer]), (second, [longer])):
        bag = saved.record.path
        got = [m.data for _, m in _decoded(bag / f'{bag.name}.mcap')[topics.ROBOT_DESCRIPTION]]
        assert got == expected


@pytest.mark.parametrize('frame_id', ['', 'w', 'wor', 'world', 'abcdefgh'])
@pytest.mark.parametrize('child', ['a', 'pocket_left/tcp', 'x' * 9])
@pytest.mark.parametrize('parent', [None, 'pocket_right/world', 'abc'])
def test_the_tcp_tf_assembled_from_pose_bytes_is_the_type_stores_serialisation(
        frame_id: str, child: str, parent: str | None) -> None:
    # rclpy's bytes (Fast DDS may leave slack at the end) of a pose with every frame_id
    # length modulo 8: the assembled TFMessage decodes to the pose (under the header's frame
    # or the parent given) and is byte for byte what rosbags' serialiser makes of it
    pose = pose_at(0.31, -0.2, 0.45, yaw=0.7)
    data = serialize_message(pose_stamped_to_msg(pose, 1_765_000_000_123_456_789, frame_id))
    fast = pose_tf_bytes(data, child, parent)
    assert fast is not None
    decoded = deserialize(fast, 'tf2_msgs/msg/TFMessage')
    assert bytes(TYPESTORE.serialize_cdr(decoded, 'tf2_msgs/msg/TFMessage')) == fast
    [transform] = decoded.transforms
    pose_msg = deserialize(data, 'geometry_msgs/msg/PoseStamped')
    assert transform.header.stamp == pose_msg.header.stamp
    assert (transform.header.frame_id, transform.child_frame_id) == (
        pose_msg.header.frame_id if parent is None else parent, child)
    t, r = transform.transform.translation, transform.transform.rotation
    p, q = pose_msg.pose.position, pose_msg.pose.orientation
    assert (t.x, t.y, t.z, r.x, r.y, r.z, r.w) == (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    assert pose_tf_bytes(b'\x00\x00' + bytes(data)[2:], child) is None  # big endian: decoded


def test_a_rig_bag_hangs_the_right_arm_under_its_own_world_joined_by_the_alignment(
        tmp_path: Path) -> None:
    """Two AR worlds in one tree: the right arm's tcp and robot base under
    ``<right>/world``, which ``/tf_static`` joins to ``world`` (the left arm's): identity
    until the rig's alignment is recorded, then the alignment, as the reader applies it."""
    left, right, rig = 'pocket_left', 'pocket_right', 'bench'
    aligned = matrix_from_pose7([0.4, -0.2, 0.05, 0.0, 0.0, 0.38268343, 0.92387953])
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    try:
        writer = root.begin(make_meta('rig', device=left, devices=(left, right), rig=rig,
                                      arm='left', start_ns=T0))
        for device in (left, right):
            writer.write(*robot_base_message(device, matrix_from_pose7(
                [0.5, 0, 0, 0, 0, 0, 1]), T0))
        for i in range(3):
            for device in (left, right):
                for msg in frame_messages(device, T0 + (i + 1) * 33_000_000,
                                          pose_at(0.1 * i), 0.01):
                    writer.write(*msg)
        alignment = pose_to_transform_msg(pose_stamped_to_msg(aligned, T0 + 100_000_000,
                                                              f'{left}/world'), f'{right}/world')
        writer.write(topics.rig_topic(rig, topics.RIG_RIGHT_IN_LEFT),
                     'geometry_msgs/msg/TransformStamped', serialize_message(alignment),
                     T0 + 100_000_000)
        record = writer.finish('complete', T0 + 200_000_000)
    finally:
        root.release()
    decoded = _decoded(record.path / f'{record.path.name}.mcap')
    parents = {t.child_frame_id: t.header.frame_id for _, m in decoded[topics.TF]
               for t in m.transforms}
    assert parents == {f'{left}/tcp': 'world', f'{right}/tcp': f'{right}/world'}
    statics = [{t.child_frame_id: t for t in m.transforms} for _, m in decoded[topics.TF_STATIC]]
    assert statics[0][f'{right}/world'].header.frame_id == 'world'
    np.testing.assert_allclose(_matrix(statics[0][f'{right}/world'].transform), np.eye(4))
    assert statics[-1][f'{right}/robot_base'].header.frame_id == f'{right}/world'
    assert statics[-1][f'{left}/robot_base'].header.frame_id == 'world'
    joined = statics[-1][f'{right}/world']
    assert joined.header.frame_id == 'world' and _stamp(joined.header) == T0 + 100_000_000
    np.testing.assert_allclose(_matrix(joined.transform), aligned, atol=1e-12)


def test_a_single_phone_bag_keeps_every_pose_under_world() -> None:
    tf = EpisodeTf([DEV], rig='bench')             # a rig name, but one device: no rig take
    topic, msgtype, data, _ = robot_base_message(DEV, np.eye(4), 10)
    derived = tf.derive(topic, msgtype, data)
    assert derived is not None
    [transform] = deserialize(derived.data, 'tf2_msgs/msg/TFMessage').transforms
    assert transform.header.frame_id == 'world'


def test_robopocket_layout_writes_the_layout_for_another_device(tmp_path: Path) -> None:
    import subprocess
    import sys

    out = tmp_path / 'layout.json'
    proc = subprocess.run([sys.executable, '-c', 'from robopocket_ros.cli import main; main()',
                           'layout', '--device', 'sim_pocket_1', '--out', str(out)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr
    text = out.read_text('utf8')
    assert 'pocket_left' not in text
    assert json.loads(text) == json.loads(
        LAYOUT.read_text('utf8').replace('pocket_left', 'sim_pocket_1'))
    assert '/sim_pocket_1/camera/image/compressed' in text and '"sim_pocket_1/robot/"' in text
