"""dataset_writer: records every device's topics into one rosbag2 (MCAP) per episode.

Devices are discovered from the ROS graph (no per-device configuration): every topic
``/<device>/<name>`` that the dataset records gets a raw subscription whose QoS follows
its publishers. Callbacks only queue the raw bytes; one disk thread runs the
:class:`~robopocket_ros.dataset.recorder.Recorder`, and publishes its outcomes: the
``episode_ack`` and ``replay`` for the phone, and ``/dataset/episodes`` for the trainer.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from msg_adapters.events import event_from_msg, json_to_msg
from nodes.kit import message_class, watch_devices
from nodes.parameters import declare_config
from nodes.qos import EVENTS, RECORD_BACKLOG, mirror, qos_to_rosbags
from nodes.runner import run_node
from robopocket_ros.config_meta import setting
from robopocket_ros.dataset import DataRoot
from robopocket_ros.dataset.cdr import TYPESTORE
from robopocket_ros.dataset.recorder import Ack, Incoming, Outcome, Recorder, Saved
from robopocket_ros.events import EventError
from robopocket_ros.wire import topics

NODE_NAME = 'dataset_writer'

RECORDED: frozenset[str] = frozenset({
    topics.IMAGE, topics.CAMERA_INFO, topics.TCP_POSE, topics.GRIPPER, topics.TRACKING,
    topics.INTERVENE, topics.EPISODE, topics.ROBOT_BASE, topics.VALIDITY, topics.JOINT_STATES,
    topics.FORESIGHT_PATH, topics.FORESIGHT_META, topics.FORESIGHT_MARKERS,
})
"""Per-device topics recorded by name; plus every ``extras/<name>`` and ``foresight/<name>``."""


def is_recorded(name: str) -> bool:
    """Whether a per-device topic (relative name) goes into the episode bags."""
    return (name in RECORDED or name.startswith(topics.EXTRAS_PREFIX)
            or name.startswith('foresight/'))


@dataclass
class DatasetWriterConfig:
    """Parameters of the dataset_writer node (defaults in config/dataset_writer.yaml)."""

    data_root: str = setting('~/robopocket_data', 'Dataset directory: episodes/, index.jsonl, '
                             'quarantine/ (created if missing)')
    discovery_period_s: float = setting(0.5, 'How often the graph is searched for new device '
                                        'topics (s)', range=(0.05, 10.0))
    preroll_s: float = setting(1.0, 'How long messages are kept back in case a start event '
                               'published before them arrives after them (s)', range=(0.0, 10.0))
    stop_grace_s: float = setting(0.3, 'After a stop, how long the episode stays open for '
                                  'messages published before it and late verdicts (s)',
                                  range=(0.0, 5.0))
    flush_period_s: float = setting(1.0, 'Recorded data is handed to the OS at least this '
                                    'often: what a crash of the writer can lose (s)',
                                    range=(0.1, 60.0))
    replay_dt: float = setting(0.1, 'Period of the replay trajectory sent to the phone after a '
                               'save (s)', range=(0.01, 1.0))
    max_episode_s: float = setting(1800.0, 'An episode with no stop after this long is saved '
                                   'incomplete (s)', range=(1.0, 86400.0))
    min_free_mb: int = setting(1000, 'Starts are refused below this much free disk; a recording '
                               'is saved incomplete below half of it (MB)', range=(0, 10_000_000))
    max_queue: int = setting(20000, 'Messages waiting for the disk thread before new ones are '
                             'dropped (and counted in the log)', range=(100, 10_000_000))


class DatasetWriterNode(Node):
    """Discovers devices, records their episodes, acknowledges them to the phones."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self.config = cfg = declare_config(self, DatasetWriterConfig)
        self.root = DataRoot(cfg.data_root)
        self.recovery = self.root.acquire()
        self.recorder = Recorder(
            self.root, preroll_ns=int(cfg.preroll_s * 1e9), grace_ns=int(cfg.stop_grace_s * 1e9),
            flush_ns=int(cfg.flush_period_s * 1e9), replay_dt=cfg.replay_dt,
            max_episode_ns=int(cfg.max_episode_s * 1e9), min_free_bytes=cfg.min_free_mb * 10**6)
        self._queue: queue.Queue[tuple[Incoming, bool] | tuple[()] | None] = queue.Queue(
            cfg.max_queue)
        self._dropped = 0
        self._subscribed: set[str] = set()
        self._skipped: set[str] = set()
        self._acks: dict[str, Publisher] = {}
        self._replays: dict[str, Publisher] = {}
        self._episodes_pub = self.create_publisher(String, topics.DATASET_EPISODES, EVENTS)
        for record in self.recovery.recovered:
            self.get_logger().warning(
                f'recovered episode {record.meta.episode_id} after a crash: '
                f'{record.meta.frames} frames, marked incomplete')
            self._episodes_pub.publish(json_to_msg(record.announcement()))
        for episode_id, where, reason in self.recovery.quarantined:
            self.get_logger().error(f'episode {episode_id} could not be recovered ({reason}): '
                                    f'moved to {where}')
        self._thread = threading.Thread(target=self._disk_loop, name='dataset-disk',
                                        daemon=True)
        self._thread.start()
        watch_devices(self, cfg.discovery_period_s, self._on_topic)
        self.get_logger().info(f'recording episodes into {self.root.root}')

    # -- discovery and callbacks (executor thread) ------------------------------------------

    def _on_topic(self, device: str, name: str, topic: str, types: list[str]) -> None:
        if (topic in self._subscribed or topic in self._skipped or not is_recorded(name)
                or len(types) != 1):
            return
        msgtype = types[0]
        if msgtype not in TYPESTORE.fielddefs:
            self._skipped.add(topic)
            self.get_logger().warning(f'{topic}: type {msgtype} is not a standard type; '
                                      'not recorded')
            return
        infos = self.get_publishers_info_by_topic(topic)
        if infos:  # only subscribers so far: look again when someone publishes
            self._subscribe(device, name, topic, msgtype, [i.qos_profile for i in infos])

    def _subscribe(self, device: str, name: str, topic: str, msgtype: str,
                   offered: list[QoSProfile]) -> None:
        qos = tuple(qos_to_rosbags(p) for p in offered)
        is_event = name == topics.EPISODE

        def callback(data: bytes, info: dict[str, int]) -> None:
            pub_ns = int(info.get('source_timestamp') or 0) or time.time_ns()
            item = Incoming(device, name, topic, msgtype, data, pub_ns, qos)
            try:
                self._queue.put_nowait((item, is_event))
            except queue.Full:
                self._dropped += 1
                if self._dropped in (1, 10, 100) or self._dropped % 1000 == 0:
                    self.get_logger().error(f'disk queue full: {self._dropped} messages '
                                            'dropped so far')

        # rclpy hands a two-argument callback the MessageInfo too; its hints omit that form.
        self.create_subscription(message_class(msgtype), topic,
                                 callback,  # type: ignore[arg-type]
                                 mirror(offered, RECORD_BACKLOG), raw=True)
        self._subscribed.add(topic)
        if device not in self._acks:
            self._acks[device] = self.create_publisher(
                String, topics.device_topic(device, topics.EPISODE_ACK), EVENTS)
            self._replays[device] = self.create_publisher(
                String, topics.device_topic(device, topics.REPLAY), EVENTS)
            self.get_logger().info(f'new device {device}')

    def ready_for(self, device: str, names: tuple[str, ...] = (topics.EPISODE,)) -> bool:
        """Whether the writer subscribes to those topics of ``device`` and a phone bridge
        hears its acknowledgements (an episode started now would be recorded and acked)."""
        ack = self._acks.get(device)
        return (ack is not None and ack.get_subscription_count() > 0 and all(
            topics.device_topic(device, n) in self._subscribed for n in names))

    # -- disk thread --------------------------------------------------------------------------

    def _disk_loop(self) -> None:
        while True:
            outcomes: list[Outcome] = []
            try:
                entry = self._queue.get(timeout=0.05)
            except queue.Empty:
                entry = ()
            if entry is None:
                break
            try:
                if entry:
                    outcomes += self._take(*entry)
                outcomes += self.recorder.poll(time.monotonic_ns())
            except Exception as exc:  # the disk thread must outlive any one bad message
                self.get_logger().error(f'dataset writer: {type(exc).__name__}: {exc}')
            self._publish(outcomes)
        self._publish(self.recorder.close('the dataset writer shut down mid-episode'))

    def _take(self, item: Incoming, is_event: bool) -> list[Outcome]:
        if not is_event:
            return self.recorder.message(item, time.monotonic_ns())
        try:
            event = event_from_msg(deserialize_message(item.data, String))
        except (EventError, ValueError) as exc:
            self.get_logger().error(f'{item.topic}: bad episode event ignored: {exc}')
            return []
        if event.device != item.device:
            self.get_logger().error(f'{item.topic}: event for device {event.device!r} ignored')
            return []
        return self.recorder.event(event, item, time.monotonic_ns())

    def _publish(self, outcomes: list[Outcome]) -> None:
        for outcome in outcomes:
            if isinstance(outcome, Ack):
                pub = self._acks.get(outcome.device)
                if pub is not None:
                    pub.publish(json_to_msg(outcome.payload))
            elif isinstance(outcome, Saved):
                self._episodes_pub.publish(json_to_msg(outcome.record.announcement()))
                self._replays[outcome.device].publish(json_to_msg(outcome.replay))

    def destroy_node(self) -> None:
        """Finish open episodes, stop the disk thread and give the data root back."""
        self._queue.put(None)
        self._thread.join(timeout=30.0)
        self.root.release()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the dataset writer."""
    run_node(DatasetWriterNode, args)


if __name__ == '__main__':
    main()
