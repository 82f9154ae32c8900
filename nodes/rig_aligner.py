"""Rig aligner node: one world for the two phones of a rig, from a printed ArUco marker.

Subscribes to both arms' ``camera/image/compressed``, ``tcp_pose``, ``gripper`` and
``tracking`` (the node kit's frame intake: joined by stamp, ``exact``) and their latched
``camera/camera_info`` and ``camera/tcp_to_camera``. At most ``rate_hz`` frames per device
(with tracking ``normal``) go to a worker thread, which looks for the marker and feeds the
core's :class:`~robopocket_ros.rig.RigAligner`; the callbacks only convert and hand over.
Once both arms hold ``min_sightings`` sightings, every new sighting republishes the
alignment on ``/rig/<rig>/alignment`` (std_msgs/String JSON) and
``/rig/<rig>/right_world_in_left`` (geometry_msgs/TransformStamped ``<left>/world →
<right>/world``), both latched. docs/rigs.md describes the procedure and the figures.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from geometry_msgs.msg import TransformStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import String

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.errors import RobopocketError
from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.msg_adapters.transform import (
    transform_stamped_from_msg,
    transform_stamped_to_msg,
)
from robopocket_ros.nodes.kit.intake import FrameIntake
from robopocket_ros.nodes.kit.parameters import declare_config
from robopocket_ros.nodes.kit.qos import LATCHED
from robopocket_ros.nodes.kit.worker import NodeWorker
from robopocket_ros.rig import DetectionLimits, MarkerSpec, RigAligner, RigError, WorldAlignment
from robopocket_ros.util.config_meta import setting
from robopocket_ros.wire import topics
from robopocket_ros.wire.decode import camera_of
from robopocket_ros.wire.errors import WireError
from robopocket_ros.wire.join import FrameJoin

NODE_NAME = 'rig_aligner'
TRACKING_OK = topics.TRACKING_STATES[0]
"""Only frames whose own tracking status says ``normal`` are used (a frame waits for it):
a pose tracked ``limited`` would misplace the marker."""
LOG_PERIOD_S = 10.0


@dataclass
class RigAlignerConfig:
    """Parameters of the rig aligner node (defaults also in config/rig_aligner.yaml)."""

    rig: str = setting('rig', "the rig's name (the phones' hello `rig`): topics /rig/<rig>/")
    left: str = setting('pocket_left', 'device of the left arm (its world is the reference)')
    right: str = setting('pocket_right', 'device of the right arm')
    rate_hz: float = setting(2.0, 'frames per second and device searched for the marker, at '
                             'most', range=(0.1, 30.0))
    min_sightings: int = setting(10, 'sightings each arm needs before an alignment is '
                                 'published', range=(1, 100000))
    max_sightings: int = setting(300, 'newest sightings per arm that are combined',
                                 range=(1, 100000))
    marker: MarkerSpec = field(default_factory=MarkerSpec)
    detection: DetectionLimits = field(default_factory=DetectionLimits)

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise RigError(f'rate_hz must be positive, got {self.rate_hz}')


@dataclass(frozen=True, eq=False)
class _Job:
    device: str
    jpeg: bytes
    camera: CameraModel
    camera_in_world: FloatArray
    stamp_ns: int


@dataclass
class _Arm:
    """One arm's latched camera state (executor-owned)."""

    device: str
    camera: CameraModel | None = None
    optical_in_tcp: FloatArray | None = None
    next_s: float = 0.0                      # monotonic: no hand-over before this


class RigAlignerNode(Node):
    """Aligns the two arms' AR worlds and publishes the alignment, latched."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(NODE_NAME, **kwargs)  # type: ignore[arg-type]
        cfg = self.config = declare_config(self, RigAlignerConfig)
        self.aligner = RigAligner(cfg.rig, cfg.left, cfg.right, cfg.marker, cfg.detection,
                                  min_sightings=cfg.min_sightings,
                                  max_sightings=cfg.max_sightings)
        self.alignment_pub = self.create_publisher(
            String, topics.rig_topic(cfg.rig, topics.RIG_ALIGNMENT), LATCHED)
        self.transform_pub = self.create_publisher(
            TransformStamped, topics.rig_topic(cfg.rig, topics.RIG_RIGHT_IN_LEFT), LATCHED)
        self.reasons: dict[str, Counter[str]] = {cfg.left: Counter(), cfg.right: Counter()}
        """Per device, what the frames handed to the worker gave (``sighting`` or why not)."""
        self.latest: WorldAlignment | None = None
        self._arms = {device: _Arm(device) for device in (cfg.left, cfg.right)}
        self._intakes: dict[str, FrameIntake] = {}
        self._jobs: dict[str, _Job] = {}     # the newest frame per device, for the worker
        self._wake = threading.Condition()
        self._logged_s = 0.0
        for device in self._arms:
            self._subscribe(device)
        self._worker = NodeWorker(self.get_logger(), 'rig-aligner', self._work,
                                  self._notify).start()
        self.get_logger().info(
            f'aligning rig {cfg.rig!r}: {cfg.right} in {cfg.left} with {cfg.marker.dictionary} '
            f'id {cfg.marker.marker_id}, {cfg.marker.size_m * 1000:g} mm')

    def _subscribe(self, device: str) -> None:
        def t(name: str) -> str:
            return topics.device_topic(device, name)

        self._intakes[device] = FrameIntake(
            self, device, FrameJoin('exact', need_image=True, need_tracking=True),
            lambda frame: self._joined(device, frame),
            ('image', 'tcp_pose', 'gripper', 'tracking'), world_only=True)
        self.create_subscription(CameraInfo, t(topics.CAMERA_INFO),
                                 lambda m: self._on_camera_info(device, m), LATCHED)
        self.create_subscription(TransformStamped, t(topics.CAMERA_EXTRINSIC),
                                 lambda m: self._on_extrinsic(device, m), LATCHED)

    # Callbacks (executor thread): convert, join, hand over. ---------------------------------

    def _warn(self, device: str, what: str, exc: Exception) -> None:
        self.get_logger().warning(f'{device}: unusable {what} ({exc})',
                                  throttle_duration_sec=5.0)

    def _on_camera_info(self, device: str, msg: CameraInfo) -> None:
        try:
            self._arms[device].camera = camera_of(msg)
        except WireError as exc:
            self._warn(device, 'camera_info', exc)

    def _on_extrinsic(self, device: str, msg: TransformStamped) -> None:
        try:
            self._arms[device].optical_in_tcp = transform_stamped_from_msg(msg)[0]
        except RobopocketError as exc:     # WireError, GeometryError
            self._warn(device, 'camera/tcp_to_camera', exc)

    def _joined(self, device: str, frame: TimedFrame) -> None:
        """Hand a complete, well-tracked frame to the worker, at most ``rate_hz``."""
        arm = self._arms[device]
        if frame.jpeg is None or frame.tracking != TRACKING_OK:
            return
        now = time.monotonic()
        if now < arm.next_s:
            return
        if arm.camera is None or arm.optical_in_tcp is None:
            self.get_logger().info(f'{device}: waiting for its camera_info and '
                                   'camera/tcp_to_camera', throttle_duration_sec=10.0)
            return
        arm.next_s = now + 1.0 / self.config.rate_hz
        job = _Job(device, frame.jpeg, arm.camera, frame.tcp_pose @ arm.optical_in_tcp,
                   frame.stamp_ns)
        with self._wake:
            self._jobs[device] = job
            self._wake.notify()

    # Worker thread. --------------------------------------------------------------------------

    def _notify(self) -> None:
        with self._wake:
            self._wake.notify()

    def _work(self, stopping: threading.Event) -> None:
        while True:
            with self._wake:
                self._wake.wait_for(lambda: stopping.is_set() or bool(self._jobs))
                if stopping.is_set():
                    return
                jobs, self._jobs = list(self._jobs.values()), {}
            for job in jobs:
                try:
                    self._process(job)
                except Exception as exc:  # the worker must survive any one bad frame
                    self.get_logger().error(f'{job.device}: alignment step failed: {exc!r}')

    def _process(self, job: _Job) -> None:
        found = self.aligner.add_frame(job.device, job.jpeg, job.camera, job.camera_in_world,
                                       job.stamp_ns)
        self.reasons[job.device][found.reason or 'sighting'] += 1
        if found.sighting is None:
            return
        alignment = self.aligner.alignment()
        if alignment is None:
            return
        self.latest = alignment
        self.alignment_pub.publish(String(data=alignment.to_json()))
        self.transform_pub.publish(transform_stamped_to_msg(
            alignment.transform, alignment.stamp_ns, topics.device_world_frame(alignment.left),
            topics.device_world_frame(alignment.right)))
        now = time.monotonic()
        if now - self._logged_s >= LOG_PERIOD_S:
            self._logged_s = now
            self.get_logger().info(
                f'rig {alignment.rig}: {alignment.right} in {alignment.left} within '
                f'{alignment.error_m * 1000:.1f} mm, {alignment.error_deg:.2f}° '
                f'(sightings {alignment.observations}; frames so far '
                f'{ {d: dict(c) for d, c in self.reasons.items()} })')

    def destroy_node(self) -> None:
        """Stop the worker (it finishes the frame in hand), then the node."""
        self._worker.stop(5.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the rig aligner node; a configuration it cannot use exits with status 2."""
    from robopocket_ros.nodes.kit.runner import run_node

    try:
        run_node(RigAlignerNode, args)
    except RobopocketError as exc:
        print(f'{NODE_NAME}: {exc}', file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == '__main__':
    main()
