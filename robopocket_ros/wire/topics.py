"""Topic names and message conventions: every name that crosses a process boundary.

Per-device topics live under ``/<device>/``; a device name matches ``DEVICE_NAME_PATTERN``.
docs/topics.md lists each topic with its type and QoS.
"""

from __future__ import annotations

import re
from typing import Final

from robopocket_ros.domain.camera import CameraKind
from robopocket_ros.wire.errors import WireError

DEVICE_NAME_PATTERN = re.compile(r'[a-z][a-z0-9_]*')
"""Device names (use ``fullmatch``)."""
EXTRAS_NAME_PATTERN = DEVICE_NAME_PATTERN

# Message conventions --------------------------------------------------------------------
WORLD_FRAME: Final = 'world'
"""frame_id of every pose the bridge publishes: the phone's AR world in ROS axes."""
GRIPPER_JOINT: Final = 'gripper_width'
"""The JointState name of the gripper opening, in metres (``gripper`` topic)."""
GRIPPER_STROKE_M: Final = 0.085
"""Full opening of the default gripper (Robotiq 2F-85), metres."""
TRACKING_STATES: Final[tuple[str, ...]] = (
    'normal', 'limited_initializing', 'limited_relocalizing', 'limited_excessive_motion',
    'limited_insufficient_features', 'not_available',
)
"""ARKit tracking states as protocol v1 names them (the ``tracking`` topic's message)."""
EXTRAS_TYPE: Final = 'sensor_msgs/msg/JointState'
"""The message type of every ``extras/<name>`` stream (stamped; one joint per value)."""
DISTORTION_MODELS: Final[dict[str, CameraKind]] = {
    'equidistant': 'fisheye', 'fisheye': 'fisheye', 'plumb_bob': 'pinhole',
    'rational_polynomial': 'pinhole', '': 'pinhole'}
"""CameraInfo ``distortion_model`` → camera kind: fisheye is OpenCV's equidistant model
(k1..k4), pinhole is ``plumb_bob`` (k1, k2, p1, p2[, k3]) or ``rational_polynomial`` (8)."""


def optical_frame(device: str) -> str:
    """frame_id of a device's camera images: ``<device>/camera_optical``."""
    return f'{device}/camera_optical'


def tcp_frame(device: str) -> str:
    """The TF frame of a device's tool centre point: ``<device>/tcp``."""
    return f'{device}/tcp'


def robot_base_frame(device: str) -> str:
    """The TF frame of the virtual robot's base a device placed: ``<device>/robot_base``."""
    return f'{device}/robot_base'


def robot_link_frame(device: str, link: str) -> str:
    """The TF frame of a URDF link of a device's virtual robot: ``<device>/robot/<link>``."""
    return f'{device}/robot/{link}'


def device_world_frame(device: str) -> str:
    """A device's own AR world where two devices' worlds meet (a rig's alignment):
    ``<device>/world``."""
    return f'{device}/world'

# Per device, relative to /<device>/ -------------------------------------------------------
IMAGE = 'camera/image/compressed'          # sensor_msgs/CompressedImage, phone_bridge
CAMERA_INFO = 'camera/camera_info'         # sensor_msgs/CameraInfo, latched, phone_bridge
CAMERA_EXTRINSIC = 'camera/tcp_to_camera'  # geometry_msgs/TransformStamped, latched, bridge
TCP_POSE = 'tcp_pose'                      # geometry_msgs/PoseStamped (world), phone_bridge
GRIPPER = 'gripper'                        # sensor_msgs/JointState gripper_width, phone_bridge
TRACKING = 'tracking'                      # diagnostic_msgs/DiagnosticStatus, phone_bridge
INTERVENE = 'intervene'                    # std_msgs/Header, phone_bridge
EPISODE = 'episode'                        # std_msgs/String JSON EpisodeEvent, phone_bridge
ROBOT_BASE = 'robot_base'                  # geometry_msgs/PoseStamped, latched, phone_bridge
SESSION = 'session'                        # std_msgs/String JSON SessionMeta, latched, bridge
EXTRAS_PREFIX = 'extras/'                  # sensor_msgs/JointState, stamped, phone_bridge
VALIDITY = 'validity'                      # diagnostic_msgs/DiagnosticArray, validator
JOINT_STATES = 'robot/joint_states'        # sensor_msgs/JointState (IK solution), validator
FORESIGHT_PATH = 'foresight/path'          # nav_msgs/Path (world), inference
FORESIGHT_META = 'foresight/meta'          # std_msgs/String JSON ForesightMeta, inference
FORESIGHT_UNCERTAINTY = 'foresight/uncertainty'  # std_msgs/String JSON, inference
FORESIGHT_MARKERS = 'foresight/markers'    # visualization_msgs/MarkerArray, inference
FORESIGHT_OVERLAY = 'camera/foresight_overlay'  # sensor_msgs/CompressedImage, inference
EPISODE_ACK = 'episode_ack'                # std_msgs/String JSON, dataset_writer → bridge
REPLAY = 'replay'                          # std_msgs/String JSON, dataset_writer → bridge

# Global -------------------------------------------------------------------------------------
DATASET_EPISODES = '/dataset/episodes'     # std_msgs/String JSON, dataset_writer → trainer
DATASET_SOURCE = '/dataset/source'         # std_msgs/String JSON, latched: root_id, url
DATASET_STATUS = '/dataset/status'         # std_msgs/String JSON, latched: size, disk
MODEL_VERSION = '/model/version'           # std_msgs/String JSON, latched: model in service
MODEL_CHECKPOINT = '/model/checkpoint'     # checkpoint bytes, trainer → inference (docs)
TRAINER_STATUS = '/trainer/status'         # std_msgs/String JSON, trainer
INFERENCE_BUSY = '/inference/busy'         # std_msgs/String JSON, inference → trainer
TF = '/tf'                                 # tf2_msgs/TFMessage: world → <device>/tcp
TF_STATIC = '/tf_static'                   # tf2_msgs/TFMessage, latched: tcp → camera, base
ROBOT_DESCRIPTION = '/robot_description'   # std_msgs/String URDF, latched, validator

# Per two-arm rig, relative to /rig/<rig>/ ------------------------------------------------
RIG_NAMESPACE = 'rig'
RIG_ROBOT_DESCRIPTION = 'robot_description'  # std_msgs/String URDF, both arms, latched, validator
RIG_JOINT_STATES = 'joint_states'            # sensor_msgs/JointState (arm-prefixed), validator
RIG_ALIGNMENT = 'alignment'                  # std_msgs/String JSON WorldAlignment, rig_aligner
RIG_RIGHT_IN_LEFT = 'right_world_in_left'    # geometry_msgs/TransformStamped, latched, rig_aligner

LATCHED_NAMES = frozenset({CAMERA_INFO, CAMERA_EXTRINSIC, ROBOT_BASE})
"""Per-device topics published latched, the device's standing state: an episode records
the last one at its start."""
RIG_TYPES: Final = {RIG_RIGHT_IN_LEFT: 'geometry_msgs/msg/TransformStamped',
                    RIG_ALIGNMENT: 'std_msgs/msg/String'}
"""The rig aligner's per-rig topics (``/rig/<rig>/<name>``) with their types: what a rig
take records of its rig."""


def device_topic(device: str, name: str) -> str:
    """The absolute name of a per-device topic, e.g. ``/pocket_left/tcp_pose``."""
    if not DEVICE_NAME_PATTERN.fullmatch(device):
        raise WireError(f'invalid device name {device!r}: must match [a-z][a-z0-9_]*')
    return f'/{device}/{name}'


def rig_topic(rig: str, name: str) -> str:
    """The absolute name of a per-rig topic, e.g. ``/rig/bench/robot_description``."""
    if not DEVICE_NAME_PATTERN.fullmatch(rig):
        raise WireError(f'invalid rig name {rig!r}: must match [a-z][a-z0-9_]*')
    return f'/{RIG_NAMESPACE}/{rig}/{name}'


def split_rig_topic(topic: str) -> tuple[str, str] | None:
    """``(rig, relative_name)`` of a per-rig topic (``/rig/<rig>/<name>``), or None."""
    parts = topic.lstrip('/').split('/', 2)
    if len(parts) != 3 or parts[0] != RIG_NAMESPACE or not DEVICE_NAME_PATTERN.fullmatch(
            parts[1]) or not parts[2]:
        return None
    return parts[1], parts[2]


def extras_topic(device: str, extras_name: str) -> str:
    """The topic of one named extras stream of a device."""
    if not EXTRAS_NAME_PATTERN.fullmatch(extras_name):
        raise WireError(f'invalid extras name {extras_name!r}: must match [a-z][a-z0-9_]*')
    return device_topic(device, EXTRAS_PREFIX + extras_name)


def split_device_topic(topic: str) -> tuple[str, str] | None:
    """``(device, relative_name)`` of a per-device topic, or None if it is not one."""
    parts = topic.lstrip('/').split('/', 1)
    if len(parts) != 2 or not DEVICE_NAME_PATTERN.fullmatch(parts[0]):
        return None
    if parts[0] in ('dataset', 'model', 'trainer', 'inference', RIG_NAMESPACE):
        return None
    return parts[0], parts[1]
