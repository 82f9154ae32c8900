"""The frame intake (robopocket_ros.wire.intake): a frame message decoded into a part and
fed to the join, the same for the live nodes and the bag reader."""

from __future__ import annotations

import numpy as np
import pytest
from dataset_helpers import jpeg_of, pose_at
from diagnostic_msgs.msg import DiagnosticStatus

from robopocket_ros.msg_adapters.diagnostics import tracking_to_status
from robopocket_ros.msg_adapters.extras import extras_to_msg
from robopocket_ros.msg_adapters.gripper import gripper_to_msg
from robopocket_ros.msg_adapters.image import compressed_to_msg
from robopocket_ros.msg_adapters.pose import pose_stamped_to_msg
from robopocket_ros.wire.errors import PartError
from robopocket_ros.wire.intake import add_part, decode_part
from robopocket_ros.wire.join import FrameJoin


def test_each_part_of_a_frame_is_decoded_and_joined() -> None:
    join = FrameJoin('exact', need_image=True, need_tracking=True, need_extras=('goal',))
    parts = [decode_part('image', compressed_to_msg(jpeg_of(3), 10, 'p/camera_optical')),
             decode_part('tracking', tracking_to_status('p', 'normal', 40, 10)),
             decode_part('extras', extras_to_msg([1.0, 2.0], 10, 'goal'), 'goal'),
             decode_part('gripper', gripper_to_msg(0.03, 10)),
             decode_part('tcp_pose', pose_stamped_to_msg(pose_at(1.0), 10, 'world'))]
    assert [p.stamp_ns for p in parts] == [10] * 5
    frames = [add_part(join, p) for p in parts]
    assert frames[:4] == [None] * 4
    frame = frames[4]
    assert frame is not None
    assert (frame.gripper_width, frame.jpeg, frame.tracking, frame.features) == (
        0.03, jpeg_of(3), 'normal', 40)
    assert frame.extras['goal'].tolist() == [1.0, 2.0]
    assert frame.tcp_pose[0, 3] == 1.0


def test_a_pose_outside_world_is_refused_only_when_asked_with_its_stamp() -> None:
    msg = pose_stamped_to_msg(np.eye(4), 7, 'map')
    assert decode_part('tcp_pose', msg).stamp_ns == 7
    with pytest.raises(PartError, match="frame 'map'") as caught:
        decode_part('tcp_pose', msg, world_only=True)
    assert (caught.value.kind, caught.value.stamp_ns, caught.value.wrong_frame) == (
        'tcp_pose', 7, True)


def test_an_unusable_message_says_its_kind_and_its_stamp_or_zero() -> None:
    msg = pose_stamped_to_msg(np.eye(4), 9, 'world')
    msg.pose.orientation.w = 0.0
    with pytest.raises(PartError) as caught:
        decode_part('tcp_pose', msg)
    assert (caught.value.kind, caught.value.stamp_ns, caught.value.wrong_frame) == (
        'tcp_pose', 9, False)
    with pytest.raises(PartError) as no_header:
        decode_part('tracking', DiagnosticStatus(message='dancing'))
    assert no_header.value.stamp_ns == 0
