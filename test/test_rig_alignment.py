"""Rig alignment: the marker's pose in synthetic images, one world for two phones, the
printable marker, and the rig_aligner node through DDS (docs/rigs.md).

Images are rendered by robopocket_ros.rig.synthetic from known camera poses (640×480,
blurred, noisy and JPEG-compressed like a phone's stream), so every estimate is compared
with the truth.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from itertools import product
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import spinning, wait_until
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, CompressedImage, JointState
from std_msgs.msg import String

from robopocket_ros.cli import main
from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.observation import decode_jpeg, encode_jpeg
from robopocket_ros.geometry import invert, matrix_from_pose7
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.geometry.rotations import rotation_angle, rotation_exp
from robopocket_ros.msg_adapters.camera import camera_info_to_msg
from robopocket_ros.msg_adapters.diagnostics import tracking_to_status
from robopocket_ros.msg_adapters.gripper import gripper_to_msg
from robopocket_ros.msg_adapters.image import compressed_to_msg
from robopocket_ros.msg_adapters.pose import pose_stamped_to_msg
from robopocket_ros.msg_adapters.transform import (
    transform_stamped_from_msg,
    transform_stamped_to_msg,
)
from robopocket_ros.nodes.kit.qos import LATCHED, STREAM_PUB
from robopocket_ros.nodes.rig_aligner import RigAlignerNode
from robopocket_ros.rig import (
    MarkerDetector,
    MarkerSpec,
    RigAligner,
    RigError,
    WorldAlignment,
    combine_poses,
)
from robopocket_ros.rig.synthetic import look_at, render_marker
from robopocket_ros.sim.render import DEFAULT_CAMERA
from robopocket_ros.wire import topics

PHONE = CameraModel('pinhole', 640, 480, 480.0, 480.0, 320.0, 240.0,
                    (0.05, -0.08, 0.0, 0.0, 0.0))
"""A phone's main camera at 640×480 (about 67° wide), slight barrel distortion."""
SPEC = MarkerSpec()                 # DICT_4X4_50 id 0, 0.10 m: the default
SIGHTING_BOUND_M = 0.002
SIGHTING_BOUND_DEG = 1.0
"""One sighting, 0.3–0.8 m away, up to 45° oblique: its pose within these (docs/rigs.md)."""
ALIGNMENT_BOUND_M = 0.002
ALIGNMENT_BOUND_DEG = 0.5
"""The right world in the left from a dozen sightings per phone, at the marker."""


def marker_view(distance: float, tilt_deg: float, azimuth_deg: float, roll_deg: float,
                aim: tuple[float, float] = (0.0, 0.0)) -> FloatArray:
    """The marker in the camera's optical frame for a camera ``distance`` from the marker,
    ``tilt_deg`` off its normal towards ``azimuth_deg``, its image turned by ``roll_deg``,
    looking at ``aim`` (a point on the marker plane)."""
    tilt, az, roll = (math.radians(v) for v in (tilt_deg, azimuth_deg, roll_deg))
    eye = distance * np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az),
                               math.cos(tilt)])
    up = (math.cos(roll), math.sin(roll), 0.0)
    return invert(look_at(eye, (aim[0], aim[1], 0.0), up))


def views(distances: tuple[float, ...], tilts: tuple[float, ...], offset: int = 0
          ) -> list[FloatArray]:
    """Every distance × tilt, each from another direction, rotation and aim point."""
    out = []
    for k, (d, tilt) in enumerate(product(distances, tilts), start=offset):
        aim = (0.03 * math.cos(k * 2.1), 0.03 * math.sin(k * 2.1))
        out.append(marker_view(d, tilt, (k * 137.5) % 360, (k * 53.0) % 360, aim))
    return out


def phone_jpeg(camera: CameraModel, marker_in_camera: FloatArray, seed: int) -> bytes:
    """What a phone would send: the rendered view blurred, noisy and JPEG-compressed."""
    rgb = render_marker(SPEC, camera, marker_in_camera, blur_sigma_px=0.7, noise_std=2.0,
                        seed=seed)
    return encode_jpeg(rgb, quality=90)


def pose_errors(estimate: FloatArray, truth: FloatArray) -> tuple[float, float]:
    """Position error (m) and rotation error (deg) of a 4×4 estimate."""
    return (float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3])),
            math.degrees(float(rotation_angle(estimate[:3, :3], truth[:3, :3]))))


# Single sightings ------------------------------------------------------------------------

@pytest.mark.parametrize(('camera', 'distances'), [
    (PHONE, (0.3, 0.4, 0.5, 0.6, 0.7, 0.8)),
    (DEFAULT_CAMERA, (0.3, 0.4, 0.5, 0.6)),   # the sim's 150° fisheye: the marker is smaller
], ids=['pinhole', 'fisheye'])
def test_sightings_from_known_poses_are_within_the_bound(
        camera: CameraModel, distances: tuple[float, ...]) -> None:
    detector = MarkerDetector(SPEC)
    truths = views(distances, (0.0, 15.0, 30.0, 45.0))
    worst = [0.0, 0.0]
    for k, truth in enumerate(truths):
        found = detector.detect(decode_jpeg(phone_jpeg(camera, truth, k)), camera)
        assert found.sighting is not None, f'view {k}: {found.reason}'
        err_m, err_deg = pose_errors(found.sighting.marker_in_camera, truth)
        assert err_m <= SIGHTING_BOUND_M and err_deg <= SIGHTING_BOUND_DEG, (k, err_m, err_deg)
        assert found.sighting.reprojection_px < 0.5
        worst = [max(worst[0], err_m), max(worst[1], err_deg)]
    assert len(truths) >= 12
    print(f'{camera.model}: {len(truths)} views, worst {worst[0] * 1000:.2f} mm, '
          f'{worst[1]:.2f}°')


def test_frames_without_a_usable_marker_give_no_sighting() -> None:
    aligner = RigAligner('bench', 'pocket_left', 'pocket_right', min_sightings=1)
    blank = encode_jpeg(np.full((480, 640, 3), 128, dtype=np.uint8))
    far = phone_jpeg(PHONE, marker_view(2.0, 10.0, 30.0, 0.0), 0)         # 24 px wide
    oblique = phone_jpeg(PHONE, marker_view(0.35, 72.0, 0.0, 0.0), 1)
    other = MarkerSpec(marker_id=7)
    wrong_id = encode_jpeg(render_marker(other, PHONE, marker_view(0.4, 10.0, 0.0, 0.0)))
    cases = {'no_marker': [blank, wrong_id], 'too_small': [far], 'too_oblique': [oblique],
             'bad_image': [b'\xff\xd8\xff\xe0' + bytes(100), b'not a jpeg at all']}
    for reason, frames in cases.items():
        for jpeg in frames:
            found = aligner.add_frame('pocket_left', jpeg, PHONE, np.eye(4), 1)
            assert (found.sighting, found.reason) == (None, reason)
    assert len(aligner.tracks['pocket_left']) == 0
    assert aligner.alignment() is None
    with pytest.raises(RigError, match='not an arm'):
        aligner.add_frame('pocket_middle', blank, PHONE, np.eye(4))


# Two phones, one world ---------------------------------------------------------------------

def test_two_phones_recover_the_right_world_in_the_left() -> None:
    marker_in_left = matrix_from_pose7([0.6, 0.1, 0.0, 0.0, 0.0, 0.0, 1.0])   # on the table
    right_in_left = np.eye(4)                    # the right phone's world: turned and moved
    right_in_left[:3, :3] = rotation_exp([0.05, -0.03, 1.2])
    right_in_left[:3, 3] = [1.5, -0.8, 0.05]
    marker_in_right = invert(right_in_left) @ marker_in_left
    aligner = RigAligner('bench', 'pocket_left', 'pocket_right', min_sightings=10)
    for side, device, marker_in_world in (
            (0, 'pocket_left', marker_in_left), (1, 'pocket_right', marker_in_right)):
        for k, seen in enumerate(views((0.35, 0.5, 0.65, 0.8), (10.0, 25.0, 40.0),
                                       offset=100 * side)):
            camera_in_world = marker_in_world @ invert(seen)
            if k == 4:   # a tracking jump: this frame's pose is 8 cm off
                camera_in_world = camera_in_world.copy()
                camera_in_world[:3, 3] += [0.08, 0.0, 0.0]
            jpeg = phone_jpeg(PHONE, seen, 100 * side + k)
            found = aligner.add_frame(device, jpeg, PHONE, camera_in_world, 1000 + k)
            assert found.sighting is not None, (device, k, found.reason)
    alignment = aligner.alignment()
    assert alignment is not None
    at_marker = marker_in_right[:3, 3]
    mapped = alignment.transform[:3, :3] @ at_marker + alignment.transform[:3, 3]
    err_m = float(np.linalg.norm(mapped - marker_in_left[:3, 3]))
    err_deg = pose_errors(alignment.transform, right_in_left)[1]
    print(f'alignment: {err_m * 1000:.2f} mm, {err_deg:.3f}° at the marker; estimated '
          f'{alignment.error_m * 1000:.2f} mm, {alignment.error_deg:.3f}°')
    assert err_m <= ALIGNMENT_BOUND_M and err_deg <= ALIGNMENT_BOUND_DEG
    assert alignment.observations == {'left': 11, 'right': 11}   # the jump left out
    assert err_m <= alignment.error_m and err_deg <= alignment.error_deg   # an honest figure
    assert alignment.error_m < 0.01
    assert alignment.stamp_ns == 1011
    back, sent = WorldAlignment.from_json(alignment.to_json()).to_dict(), alignment.to_dict()
    for key in ('right_world_in_left', 'marker_in_left', 'marker_in_right'):
        assert np.allclose(back.pop(key), sent.pop(key), atol=1e-12)
    assert back == sent
    assert (back['rig'], back['left'], back['right']) == ('bench', 'pocket_left', 'pocket_right')


def test_combining_sightings_drops_outliers() -> None:
    rng = np.random.default_rng(3)
    truth = matrix_from_pose7([0.2, -0.1, 0.4, 0.1, 0.2, 0.3, 0.9])
    poses = []
    for k in range(23):
        noise = np.eye(4)
        noise[:3, :3] = rotation_exp(rng.normal(0.0, math.radians(0.2), 3))
        noise[:3, 3] = rng.normal(0.0, 0.001, 3)
        if k < 3:        # flipped (the planar ambiguity) and jumped sightings
            noise[:3, :3] = rotation_exp([math.radians(20.0), 0.0, 0.0])
            noise[:3, 3] += [0.0, 0.05 * k, 0.0]
        poses.append(truth @ noise)
    estimate = combine_poses(np.stack(poses))
    err_m, err_deg = pose_errors(estimate.marker_in_world, truth)
    assert (estimate.used, estimate.total) == (20, 23)
    assert err_m < 0.001 and err_deg < 0.2
    assert 0.001 < estimate.error_m < 0.004 and 0.2 < estimate.error_deg < 0.8


def test_world_alignment_json_refuses_what_it_cannot_read() -> None:
    for text in ('', '{}', '[1]', '{"rig": "r"}', 'null'):
        with pytest.raises(RigError, match='not a world alignment'):
            WorldAlignment.from_json(text)


def test_marker_spec_refuses_unknown_markers() -> None:
    with pytest.raises(RigError, match=r'ids 0\.\.49'):
        MarkerSpec(marker_id=50)
    with pytest.raises(RigError, match='dictionary'):
        MarkerSpec(dictionary='DICT_9X9_1')  # type: ignore[arg-type]
    with pytest.raises(RigError, match='positive'):
        MarkerSpec(size_m=0.0)


# The printable marker ----------------------------------------------------------------------

def test_rig_marker_writes_a_png_at_its_true_size(tmp_path: Path) -> None:
    out = tmp_path / 'marker.png'
    with pytest.raises(SystemExit) as done:
        main(['rig', 'marker', str(out), '--size-mm', '100'])
    assert done.value.code == 0
    png = out.read_bytes()
    assert png[:8] == b'\x89PNG\r\n\x1a\n'
    phys = png.index(b'pHYs')
    per_m = int.from_bytes(png[phys + 4:phys + 8], 'big')
    assert round(per_m * 0.0254) == 300
    page = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    found, ids, _ = cv2.aruco.ArucoDetector(SPEC.aruco_dictionary()).detectMarkers(page)
    assert ids is not None and ids.ravel().tolist() == [0]
    side_px = np.linalg.norm(np.diff(found[0].reshape(4, 2)[:2], axis=0))
    assert abs(side_px / per_m - 0.100) < 0.0005            # 100 mm when printed at 300 dpi
    with pytest.raises(SystemExit) as again:
        main(['rig', 'marker', str(out)])
    assert again.value.code == 2                            # exists: --force replaces it


# The node ------------------------------------------------------------------------------------

class FakeRig:
    """Publishes what the phone bridge publishes for two phones that see the marker."""

    def __init__(self, context: Context, devices: tuple[str, str]) -> None:
        self.node = Node('fake_rig', context=context)
        self.devices = devices
        self.optical_in_tcp = matrix_from_pose7([0.0, 0.06, -0.15, 0.12, 0.0, 0.0, 0.993])
        self.pub: dict[tuple[str, str], object] = {}
        for device in devices:
            for name, kind in ((topics.IMAGE, CompressedImage), (topics.TCP_POSE, PoseStamped),
                               (topics.GRIPPER, JointState), (topics.TRACKING, DiagnosticStatus)):
                self.pub[device, name] = self.node.create_publisher(
                    kind, topics.device_topic(device, name), STREAM_PUB)
            info = self.node.create_publisher(
                CameraInfo, topics.device_topic(device, topics.CAMERA_INFO), LATCHED)
            info.publish(camera_info_to_msg(PHONE, 1, topics.optical_frame(device)))
            extrinsic = self.node.create_publisher(
                TransformStamped, topics.device_topic(device, topics.CAMERA_EXTRINSIC), LATCHED)
            extrinsic.publish(transform_stamped_to_msg(
                self.optical_in_tcp, 1, topics.tcp_frame(device), topics.optical_frame(device)))
            self.pub[device, 'info'], self.pub[device, 'extrinsic'] = info, extrinsic
        self.alignments: list[WorldAlignment] = []
        self.transforms: list[TransformStamped] = []
        self.node.create_subscription(
            String, topics.rig_topic('bench', topics.RIG_ALIGNMENT),
            lambda m: self.alignments.append(WorldAlignment.from_json(m.data)), LATCHED)
        self.node.create_subscription(
            TransformStamped, topics.rig_topic('bench', topics.RIG_RIGHT_IN_LEFT),
            self.transforms.append, LATCHED)

    def send(self, device: str, jpeg: bytes, camera_in_world: FloatArray, stamp_ns: int,
             tracking: str = 'normal') -> None:
        """One frame as the bridge publishes it: tracking, image, gripper, then the pose."""
        tcp = camera_in_world @ invert(self.optical_in_tcp)
        self.pub[device, topics.TRACKING].publish(  # type: ignore[attr-defined]
            tracking_to_status(device, tracking, 300, stamp_ns))
        self.pub[device, topics.IMAGE].publish(  # type: ignore[attr-defined]
            compressed_to_msg(jpeg, stamp_ns, topics.optical_frame(device)))
        self.pub[device, topics.GRIPPER].publish(  # type: ignore[attr-defined]
            gripper_to_msg(0.05, stamp_ns))
        self.pub[device, topics.TCP_POSE].publish(  # type: ignore[attr-defined]
            pose_stamped_to_msg(tcp, stamp_ns, topics.WORLD_FRAME))


@pytest.fixture
def aligner_node(ros_context: Context) -> Iterator[RigAlignerNode]:
    params = [Parameter('rig', value='bench'), Parameter('rate_hz', value=20.0),
              Parameter('min_sightings', value=6), Parameter('marker.size_m', value=0.1)]
    node = RigAlignerNode(context=ros_context, parameter_overrides=params)
    yield node
    node.destroy_node()


def test_the_node_publishes_the_latched_alignment_of_two_fake_phones(
        ros_context: Context, executor: SingleThreadedExecutor,
        aligner_node: RigAlignerNode) -> None:
    marker_in_left = matrix_from_pose7([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    right_in_left = np.eye(4)
    right_in_left[:3, :3] = rotation_exp([0.0, 0.0, -2.0])
    right_in_left[:3, 3] = [0.9, 0.7, -0.02]
    in_world = {'pocket_left': marker_in_left,
                'pocket_right': invert(right_in_left) @ marker_in_left}
    rig = FakeRig(ros_context, ('pocket_left', 'pocket_right'))
    frames = {device: [(phone_jpeg(PHONE, seen, k), in_world[device] @ invert(seen))
                       for k, seen in enumerate(views((0.4, 0.6), (10.0, 25.0, 40.0),
                                                      offset=10 * side))]
              for side, device in enumerate(rig.devices)}
    stamp = [1_000_000_000]

    def sent_one_more() -> bool:
        stamp[0] += 50_000_000
        for device, shots in frames.items():
            jpeg, camera_in_world = shots[(stamp[0] // 50_000_000) % len(shots)]
            # A limited-tracking frame with a wrong pose in between: never used.
            rig.send(device, jpeg, camera_in_world @ rotation_pose(0.3), stamp[0] - 1,
                     'limited_excessive_motion')
            rig.send(device, jpeg, camera_in_world, stamp[0])
        return bool(rig.alignments) and bool(rig.transforms)

    with spinning(executor, aligner_node, rig.node):
        wait_until(sent_one_more, timeout=60.0, what='the rig alignment')
    alignment = rig.alignments[-1]
    assert (alignment.rig, alignment.left, alignment.right) == (
        'bench', 'pocket_left', 'pocket_right')
    assert min(alignment.observations.values()) >= 6
    for device, track in aligner_node.aligner.tracks.items():   # no limited frame used
        for pose in track.poses():
            assert pose_errors(pose, in_world[device])[0] <= SIGHTING_BOUND_M
    err_m, err_deg = pose_errors(alignment.marker_in_left, marker_in_left)
    assert err_m <= ALIGNMENT_BOUND_M and err_deg <= ALIGNMENT_BOUND_DEG
    mapped = alignment.transform @ in_world['pocket_right']
    assert pose_errors(mapped, marker_in_left)[0] <= ALIGNMENT_BOUND_M
    assert pose_errors(alignment.transform, right_in_left)[1] <= ALIGNMENT_BOUND_DEG
    transform, stamp_ns, parent, child = transform_stamped_from_msg(rig.transforms[-1])
    assert (parent, child) == ('pocket_left/world', 'pocket_right/world')
    assert stamp_ns % 50_000_000 == 0                 # a normal frame's stamp
    assert pose_errors(transform, right_in_left)[1] <= ALIGNMENT_BOUND_DEG
    assert aligner_node.reasons['pocket_left']['sighting'] >= 6


def rotation_pose(angle: float) -> FloatArray:
    """A 4×4 rotation about z by ``angle`` radians."""
    pose = np.eye(4)
    pose[:3, :3] = rotation_exp([0.0, 0.0, angle])
    return pose
