"""The frame contract's join (robopocket_ros.wire.join): the exact rule of the live nodes,
the hold rule of the dataset reader, and that the same messages give the same frames live
and from a bag."""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from dataset_helpers import frame_messages, jpeg_of, make_meta, pose_at, write_episode
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CompressedImage, JointState

from robopocket_ros.dataset import DataRoot, EpisodeReader
from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.wire import topics
from robopocket_ros.wire.decode import extras_of, gripper_of, pose_of
from robopocket_ros.wire.decode import jpeg_of as decode_jpeg
from robopocket_ros.wire.errors import WireError
from robopocket_ros.wire.join import FrameJoin

DEV = 'pocket_left'


def test_exact_join_completes_a_frame_once_its_needed_parts_of_one_stamp_arrived() -> None:
    join = FrameJoin('exact', need_image=True)
    assert join.add_extras('force', 10, np.array([1.0], np.float32)) is None
    assert join.add_pose(10, pose_at(1.0)) is None
    assert join.add_gripper(10, 0.03) is None
    assert join.add_gripper(20, 0.04) is None
    frame = join.add_image(10, b'jpeg')
    assert frame is not None
    assert (frame.stamp_ns, frame.gripper_width, frame.jpeg, frame.seq) == (10, 0.03, b'jpeg', 0)
    assert frame.tcp_pose[0, 3] == 1.0
    assert list(frame.extras) == ['force']
    assert join.add_pose(5, pose_at(0.0)) is None   # older than the last frame: given up
    assert join.take_dropped() == [5]
    join.add_pose(20, pose_at(0.0))
    second = join.add_image(20, b'j2')
    assert second is not None and second.seq == 1
    assert second.extras == {}   # frame 10's extras belong to frame 10 only


def test_exact_join_waits_for_every_needed_extras_stream_of_the_frame_stamp() -> None:
    join = FrameJoin('exact', need_extras=('force', 'goal'))
    join.add_extras('force', 10, np.array([1.0], np.float32))
    join.add_extras('goal', 20, np.array([9.0], np.float32))   # the next frame's goal
    join.add_gripper(10, 0.03)
    assert join.add_pose(10, pose_at(0.0)) is None              # frame 10 lacks its goal
    frame = join.add_extras('goal', 10, np.array([2.0], np.float32))
    assert frame is not None and frame.stamp_ns == 10
    assert {k: v.tolist() for k, v in frame.extras.items()} == {'force': [1.0], 'goal': [2.0]}
    join.add_extras('force', 20, np.array([3.0], np.float32))
    join.add_gripper(20, 0.04)
    second = join.add_pose(20, pose_at(0.0))
    assert second is not None
    assert {k: v.tolist() for k, v in second.extras.items()} == {'force': [3.0], 'goal': [9.0]}


def test_exact_join_keeps_a_bounded_number_of_stamps_and_reports_the_poses_it_gave_up() -> None:
    join = FrameJoin('exact', need_extras=('force',), max_pending=2)
    for stamp in (10, 20, 30):
        join.add_gripper(stamp, 0.01)
        assert join.add_pose(stamp, pose_at(0.0)) is None
    assert join.take_dropped() == [10]                      # pushed out by stamp 30
    assert join.add_extras('force', 10, np.array([1.0], np.float32)) is None
    frame = join.add_extras('force', 30, np.array([2.0], np.float32))
    assert frame is not None and frame.stamp_ns == 30
    assert join.take_dropped() == [20]                      # older than the completed 30
    assert join.take_dropped() == []


def test_exact_join_with_tracking_carries_the_state_and_feature_count_of_the_stamp() -> None:
    join = FrameJoin('exact', need_tracking=True)
    join.add_tracking(20, 'normal', 80)                    # the next frame's tracking
    join.add_gripper(10, 0.02)
    assert join.add_pose(10, pose_at(0.0)) is None          # frame 10 lacks its tracking
    frame = join.add_tracking(10, 'limited_relocalizing', 12)
    assert frame is not None
    assert (frame.tracking, frame.features, frame.jpeg) == ('limited_relocalizing', 12, None)


def test_hold_join_gives_every_pose_a_frame_with_the_latest_parts_at_or_before_it() -> None:
    join = FrameJoin('hold')
    assert join.add_pose(5, pose_at(0.0)) is None           # before the first gripper
    join.add_gripper(10, 0.03)
    join.add_image(10, b'a')
    first = join.add_pose(10, pose_at(0.1))
    second = join.add_pose(20, pose_at(0.2))                # no image or gripper of its own
    assert first is not None and second is not None
    assert (second.jpeg, second.gripper_width, second.seq) == (b'a', 0.03, 1)
    assert join.take_dropped() == []


def test_unknown_join_rule_is_refused() -> None:
    with pytest.raises(WireError, match="join rule 'nearest'"):
        FrameJoin('nearest')  # type: ignore[arg-type]


MSG_TYPES: dict[str, Any] = {'geometry_msgs/msg/PoseStamped': PoseStamped,
                             'sensor_msgs/msg/JointState': JointState,
                             'sensor_msgs/msg/CompressedImage': CompressedImage}


def _live_frames(messages: list[tuple[str, str, bytes, int]], join: FrameJoin, seed: int
                 ) -> list[TimedFrame]:
    """A live node's join of the same messages as rclpy messages, each frame's parts
    arriving in a random order (as separate DDS topics may deliver them)."""
    rng = random.Random(seed)
    by_stamp: dict[int, list[tuple[str, Any]]] = {}
    for topic, msgtype, data, _ in messages:
        msg = deserialize_message(data, MSG_TYPES[msgtype])
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        by_stamp.setdefault(stamp, []).append((topic, msg))
    frames = []
    for stamp in sorted(by_stamp):
        parts = by_stamp[stamp]
        rng.shuffle(parts)
        for topic, msg in parts:
            rel = topic.split('/', 2)[2]
            if rel == topics.TCP_POSE:
                pose, s, _ = pose_of(msg)
                frame = join.add_pose(s, pose)
            elif rel == topics.GRIPPER:
                width, s = gripper_of(msg)
                frame = join.add_gripper(s, width)
            elif rel == topics.IMAGE:
                jpeg, s = decode_jpeg(msg)
                frame = join.add_image(s, jpeg)
            else:
                values, s = extras_of(msg)
                frame = join.add_extras(rel[len(topics.EXTRAS_PREFIX):], s, values)
            if frame is not None:
                frames.append(frame)
    return frames


def _assert_same_state(live: TimedFrame, held: TimedFrame) -> None:
    np.testing.assert_array_equal(live.tcp_pose, held.tcp_pose)
    assert live.gripper_width == held.gripper_width
    assert {k: v.tolist() for k, v in live.extras.items()} == {
        k: v.tolist() for k, v in held.extras.items()}


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_the_same_messages_give_the_same_frames_live_and_from_the_bag(tmp_path: Path,
                                                                      seed: int) -> None:
    """30 Hz poses with an image on every third frame. An image policy's live join (image
    needed) gives exactly the reader's frames of the image stamps; a low-dim policy's live
    join gives every stamp with the reader's pose, gripper and extras."""
    start = 10**18
    messages = []
    for i in range(60):
        stamp = start + i * 33_333_333
        messages += frame_messages(DEV, stamp, pose_at(0.01 * i, yaw=0.02 * i), 0.001 * i,
                                   jpeg_of(4 * i) if i % 3 == 0 else None,
                                   {'force': [float(i), -0.5 * i]})
    root = DataRoot(tmp_path)
    root.acquire()
    try:
        record = write_episode(root, make_meta('ep', DEV, start), messages)
    finally:
        root.release()
    with EpisodeReader(record) as reader:
        bag = {f.stamp_ns: f for f in reader.frames()}
    assert len(bag) == 60

    image_join = FrameJoin('exact', need_image=True, need_extras=('force',))
    with_images = _live_frames(messages, image_join, seed)
    assert [f.stamp_ns for f in with_images] == sorted(bag)[::3]
    for frame in with_images:
        _assert_same_state(frame, bag[frame.stamp_ns])
        assert frame.jpeg == bag[frame.stamp_ns].jpeg

    low_dim = _live_frames(messages, FrameJoin('exact', need_extras=('force',)), seed)
    assert [f.stamp_ns for f in low_dim] == sorted(bag)
    for frame in low_dim:
        _assert_same_state(frame, bag[frame.stamp_ns])
