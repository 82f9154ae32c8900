"""dataset_writer: records every device's topics into one rosbag2 (MCAP) per episode.

Devices are discovered from the ROS graph (no per-device configuration): every topic
``/<device>/<name>`` that the dataset records gets a raw subscription whose QoS follows
its publishers, within caps (``max_topics`` in all, the standard names plus ``max_extras``
per device). Discovery is incremental: only topics not seen before are looked at. A device
silent for ``idle_device_s`` keeps only its ``tcp_pose`` subscription (its next frame wakes
it up) and loses its recorder state; once that topic has no publisher it is forgotten.
Every episode records the URDF latched on ``/robot_description`` (a validator's), and its
bag gets the virtual robot's link TF derived from it; without one, no link TF (logged once,
at the first episode). Every rig's world alignment topics in the graph
(``/rig/<rig>/right_world_in_left``, ``/rig/<rig>/alignment``) are subscribed latched; the
recorder puts them into that rig's takes. Callbacks only queue the raw bytes, per device
(:mod:`~robopocket_ros.dataset.recording.queues`); one disk thread serves the devices in
turn, runs the :class:`~robopocket_ros.dataset.recording.recorder.Recorder`, and publishes
its outcomes: the ``episode_ack`` and ``replay`` for the phone, and ``/dataset/episodes``
for the trainer.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from rclpy.subscription import Subscription
from std_msgs.msg import String

from robopocket_ros.dataset import DataRoot
from robopocket_ros.dataset.catalogue.index import EpisodeRecord
from robopocket_ros.dataset.catalogue.usage import UsageMeter
from robopocket_ros.dataset.cdr import TYPESTORE
from robopocket_ros.dataset.recording.queues import DeviceQueues, Forget, Item
from robopocket_ros.dataset.recording.recorder import Ack, Incoming, Outcome, Recorder, Saved
from robopocket_ros.dataset.recording.tf import LATCHED_QOS
from robopocket_ros.dataset.remote.serving import EpisodeServer, ServeSettings, episode_server
from robopocket_ros.domain.errors import EventError
from robopocket_ros.msg_adapters.events import event_from_msg, json_to_msg
from robopocket_ros.nodes.kit.graph import GraphWatch, message_class
from robopocket_ros.nodes.kit.parameters import declare_config
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, RECORD_BACKLOG, mirror, qos_to_rosbags
from robopocket_ros.nodes.kit.runner import run_node
from robopocket_ros.nodes.kit.worker import NodeWorker
from robopocket_ros.util.config_meta import setting
from robopocket_ros.wire import topics

NODE_NAME = 'dataset_writer'

RECORDED: frozenset[str] = frozenset({
    topics.IMAGE, topics.CAMERA_INFO, topics.CAMERA_EXTRINSIC, topics.TCP_POSE, topics.GRIPPER,
    topics.TRACKING, topics.INTERVENE, topics.EPISODE, topics.ROBOT_BASE, topics.VALIDITY,
    topics.JOINT_STATES, topics.FORESIGHT_PATH, topics.FORESIGHT_META, topics.FORESIGHT_MARKERS,
    topics.FORESIGHT_UNCERTAINTY,
})
"""Per-device topics recorded by name (the 15 standard names a new device needs room for);
plus every ``extras/<name>`` and ``foresight/<name>``."""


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
    max_queue: int = setting(20000, 'Messages of one device waiting for the disk thread before '
                             'new ones are dropped (the episode is saved incomplete)',
                             range=(100, 10_000_000))
    max_queue_mb: int = setting(1024, 'Bytes of all devices waiting for the disk thread before '
                                'the largest queue loses its oldest message (MB)',
                                range=(1, 1_000_000))
    max_topics: int = setting(1024, 'Device topics subscribed at most; a new device is refused '
                              'unless all its standard topics fit', range=(16, 100_000))
    max_extras: int = setting(32, 'extras/ and foresight/ topics subscribed per device beyond '
                              'the standard names', range=(0, 10_000))
    idle_device_s: float = setting(300.0, 'A device with no message and no open episode for '
                                   'this long keeps only its tcp_pose subscription (s)',
                                   range=(0.1, 86400.0))
    status_period_s: float = setting(5.0, 'How often the data root\'s size and free disk '
                                     'are published on /dataset/status (s)',
                                     range=(0.5, 3600.0))
    serve: ServeSettings = field(default_factory=ServeSettings)


WAKE = topics.TCP_POSE
"""The topic kept of an idle device: its next frame makes the writer subscribe again."""
REFUSAL_LOG_S = 10.0
SUBSCRIBE_PER_PASS = 64
"""Subscriptions one discovery pass makes at most (each takes milliseconds of the executor
that also takes the recorded messages); the rest wait for the next pass."""
"""Refused topics are logged at most this often, as a count."""


@dataclass
class _Device:
    """The subscriptions and publishers of one device the writer records."""

    subs: dict[str, Subscription] = field(default_factory=dict)   # by relative name
    seen: set[str] = field(default_factory=set)     # its topics the discovery has handled
    extras: int = 0
    ack: Publisher | None = None
    replay: Publisher | None = None
    last_ns: int = 0                                # monotonic, of its last message
    idle: bool = False
    woken: bool = False

    def budget(self) -> int:
        """Topics it holds of ``max_topics``: the standard ones are reserved while awake."""
        return len(self.subs) if self.idle else len(RECORDED) + self.extras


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
        self._queues = DeviceQueues(cfg.max_queue, cfg.max_queue_mb * 2**20)
        self._logged_drops = 0
        self._devices: dict[str, _Device] = {}
        self._graph = GraphWatch(self, self._consider,
                                 lambda: self._made >= SUBSCRIBE_PER_PASS)
        self._refused: set[str] = set()     # looked at again when a device frees its topics
        self._refusals = 0
        self._refusal_logged_ns = 0
        self._made = 0                      # subscriptions made in this discovery pass
        self._pub_lock = threading.Lock()  # the disk thread publishes, discovery destroys
        self._episodes_pub = self.create_publisher(String, topics.DATASET_EPISODES, EVENTS)
        self._description: tuple[bytes, int] | None = None   # for the disk thread to take
        self._description_lock = threading.Lock()
        self.has_robot_description = False
        self._said_no_description = False
        self._rig_subs: dict[str, Subscription] = {}     # by topic
        self._rig_inbox: list[Incoming] = []             # for the disk thread to take
        self._rig_lock = threading.Lock()
        self.server: EpisodeServer | None = None
        if cfg.serve.host:
            self.server = episode_server(self.root, cfg.serve)
            self.server.start()
        self.source = {'root_id': self.root.root_id(),
                       'url': cfg.serve.url(self.server.port) if self.server else ''}
        """What trainers need to find these episodes (``/dataset/source``, latched)."""
        self.create_publisher(String, topics.DATASET_SOURCE, LATCHED).publish(
            json_to_msg(self.source))
        if self.server is not None:
            self.get_logger().info(f"serving finished episodes at {self.source['url']}")
        for record in self.recovery.recovered:
            self.get_logger().warning(
                f'recovered episode {record.meta.episode_id} after a crash: '
                f'{record.meta.frames} frames, marked incomplete')
            self._announce(record)
        for episode_id, where, reason in self.recovery.quarantined:
            self.get_logger().error(f'episode {episode_id} could not be recovered ({reason}): '
                                    f'moved to {where}')
        self._worker = NodeWorker(self.get_logger(), 'dataset-disk',
                                  lambda _: self._disk_loop(), self._queues.close).start()
        # rclpy hands a two-argument callback the MessageInfo too; its hints omit that form.
        self.create_subscription(String, topics.ROBOT_DESCRIPTION,
                                 self._on_description, LATCHED, raw=True)  # type: ignore[arg-type]
        self._usage = UsageMeter(self.root, cfg.min_free_mb * 10**6)
        self._status_pub = self.create_publisher(String, topics.DATASET_STATUS, LATCHED)
        self.create_timer(cfg.status_period_s, self._publish_status)
        self._publish_status()
        self.create_timer(cfg.discovery_period_s, self._look)
        self._look()
        self.get_logger().info(f'recording episodes into {self.root.root}')

    # -- discovery and callbacks (executor thread) ------------------------------------------

    def subscribed_topics(self) -> int:
        """How many device topics the writer subscribes to now."""
        return sum(len(d.subs) for d in self._devices.values())

    def _look(self) -> None:
        """One discovery pass: new topics only (at most SUBSCRIBE_PER_PASS subscriptions
        made, so a churn of devices never holds the executor for long), then idle
        devices."""
        self._made = 0
        self._graph.look()
        self._sweep_idle(time.monotonic_ns())

    def _consider(self, topic: str, types: list[str]) -> bool:
        """Subscribe to a new topic if it is recorded and fits; whether it was handled
        (False: no publisher yet, looked at again next pass)."""
        rig = topics.split_rig_topic(topic)
        if rig is not None:
            if types == [topics.RIG_TYPES.get(rig[1])] and topic not in self._rig_subs:
                self._subscribe_rig(topic, rig[1], types[0])
            return True
        split = topics.split_device_topic(topic)
        if split is None or not is_recorded(split[1]) or len(types) != 1:
            return True
        device, name = split
        msgtype = types[0]
        dev = self._devices.get(device)
        if dev is not None and (dev.idle or name in dev.subs):
            dev.seen.add(topic)                 # an idle device's: when its next frame comes
            return True
        if msgtype not in TYPESTORE.fielddefs:
            self.get_logger().warning(f'{topic}: type {msgtype} is not a standard type; '
                                      'not recorded')
            return True
        extra = name not in RECORDED
        used = sum(d.budget() for d in self._devices.values())
        if dev is None and used + len(RECORDED) > self.config.max_topics:
            return self._refuse(topic, f'max_topics ({self.config.max_topics}) reached')
        if extra and dev is not None and dev.extras >= self.config.max_extras:
            return self._refuse(topic, f'max_extras ({self.config.max_extras}) of {device} '
                                       'reached')
        if extra and used + 1 > self.config.max_topics:
            return self._refuse(topic, f'max_topics ({self.config.max_topics}) reached')
        infos = self.get_publishers_info_by_topic(topic)
        if not infos:  # only subscribers so far: look again when someone publishes
            return False
        self._subscribe(device, name, topic, msgtype, [i.qos_profile for i in infos])
        return True

    def _refuse(self, topic: str, why: str) -> bool:
        self._graph.known.add(topic)
        self._refused.add(topic)
        self._refusals += 1
        now = time.monotonic_ns()
        if now - self._refusal_logged_ns >= REFUSAL_LOG_S * 1e9:
            self._refusal_logged_ns = now
            self.get_logger().warning(f'{self._refusals} device topics refused so far; '
                                      f'latest {topic}: {why}')
        return True

    def _subscribe(self, device: str, name: str, topic: str, msgtype: str,
                   offered: list[QoSProfile]) -> None:
        qos = tuple(qos_to_rosbags(p) for p in offered)
        is_event = name == topics.EPISODE
        dev = self._devices.get(device)
        if dev is None:
            dev = self._devices[device] = _Device(last_ns=time.monotonic_ns())
            self.get_logger().info(f'new device {device}')
        with self._pub_lock:
            if dev.ack is None:
                dev.ack = self.create_publisher(
                    String, topics.device_topic(device, topics.EPISODE_ACK), EVENTS)
                dev.replay = self.create_publisher(
                    String, topics.device_topic(device, topics.REPLAY), EVENTS)

        def callback(data: bytes, info: dict[str, int]) -> None:
            dev.last_ns = time.monotonic_ns()
            dev.woken = dev.idle
            pub_ns = int(info.get('source_timestamp') or 0) or time.time_ns()
            if not self._queues.put(Incoming(device, name, topic, msgtype, data, pub_ns, qos),
                                    is_event):
                self._log_drops()

        # rclpy hands a two-argument callback the MessageInfo too; its hints omit that form.
        self._made += 1
        dev.subs[name] = self.create_subscription(
            message_class(msgtype), topic, callback,  # type: ignore[arg-type]
            mirror(offered, RECORD_BACKLOG), raw=True)
        dev.seen.add(topic)
        dev.extras += name not in RECORDED

    def _subscribe_rig(self, topic: str, name: str, msgtype: str) -> None:
        """A rig's alignment topic, latched (the aligner publishes on it at new sightings
        only): its messages are handed to the disk thread."""
        def callback(data: bytes, info: dict[str, int]) -> None:
            pub_ns = int(info.get('source_timestamp') or 0) or time.time_ns()
            with self._rig_lock:
                self._rig_inbox.append(Incoming('', name, topic, msgtype, data, pub_ns,
                                                (LATCHED_QOS,)))

        self._made += 1
        # rclpy hands a two-argument callback the MessageInfo too; its hints omit that form.
        self._rig_subs[topic] = self.create_subscription(
            message_class(msgtype), topic, callback, LATCHED, raw=True)  # type: ignore[arg-type]
        self.get_logger().info(f'recording {topic} into the rig\'s takes')

    def _on_description(self, data: bytes, info: dict[str, int]) -> None:
        """The URDF on ``/robot_description``: handed to the disk thread."""
        pub_ns = int(info.get('source_timestamp') or 0) or time.time_ns()
        with self._description_lock:
            self._description = (data, pub_ns)
        if not self.has_robot_description:
            self.get_logger().info(f'{topics.ROBOT_DESCRIPTION} received ({len(data)} bytes): '
                                   'episodes record it and the robot\'s link TF')
        self.has_robot_description = True

    def _log_drops(self) -> None:
        dropped = self._queues.dropped
        if dropped >= 2 * self._logged_drops or dropped - self._logged_drops >= 1000:
            self._logged_drops = dropped
            self.get_logger().error(f'disk queue full: {dropped} messages dropped so far '
                                    '(their episodes are saved incomplete)')

    def _sweep_idle(self, now_ns: int) -> None:
        """Idle devices keep only their wake-up subscription; woken ones are looked at again;
        idle ones whose wake-up topic lost its publishers are forgotten."""
        idle_ns = self.config.idle_device_s * 1e9
        queued = self._queues.queued()
        for device, dev in list(self._devices.items()):
            if dev.idle and dev.woken:
                dev.woken = False
                used = sum(d.budget() for d in self._devices.values())
                if used - dev.budget() + len(RECORDED) > self.config.max_topics:
                    self._refuse(topics.device_topic(device, WAKE),
                                 f'max_topics ({self.config.max_topics}) reached')
                    continue
                self.get_logger().info(f'device {device} is back')
                dev.idle = False
                self._graph.forget(dev.seen)
                dev.seen.clear()
            elif dev.idle:
                if self.count_publishers(topics.device_topic(device, WAKE)) == 0:
                    self._drop_device(device, dev, keep=())
                    del self._devices[device]
                    self.get_logger().info(f'device {device} forgotten (no publisher)')
            elif (now_ns - dev.last_ns > idle_ns and not self.recorder.recording(device)
                    and device not in queued):
                self._drop_device(device, dev, keep=(WAKE,))
                if not dev.subs:
                    del self._devices[device]
                dev.idle = True
                self.get_logger().info(f'device {device} idle for {self.config.idle_device_s} s: '
                                       'subscriptions dropped')

    def _drop_device(self, device: str, dev: _Device, keep: tuple[str, ...]) -> None:
        for name in [n for n in dev.subs if n not in keep]:
            self.destroy_subscription(dev.subs.pop(name))
        dev.extras = 0
        with self._pub_lock:
            for pub in (dev.ack, dev.replay):
                if pub is not None:
                    self.destroy_publisher(pub)
            dev.ack = dev.replay = None
        if not dev.subs:
            self._graph.forget(dev.seen)
            dev.seen.clear()
        self._graph.forget(self._refused)          # topics freed: refused ones may fit now
        self._refused.clear()
        self._queues.forget(device)

    def ready_for(self, device: str, names: tuple[str, ...] = (topics.EPISODE,)) -> bool:
        """Whether the writer subscribes to those topics of ``device`` and a phone bridge
        hears its acknowledgements (an episode started now would be recorded and acked)."""
        dev = self._devices.get(device)
        if dev is None or dev.idle or dev.ack is None:
            return False
        return dev.ack.get_subscription_count() > 0 and all(n in dev.subs for n in names)

    # -- disk thread --------------------------------------------------------------------------

    def _disk_loop(self) -> None:
        while (served := self._queues.get(timeout=0.05)) is not None:
            outcomes: list[Outcome] = []
            try:
                with self._description_lock:
                    description, self._description = self._description, None
                if description is not None:    # before the messages that came after it
                    outcomes += self.recorder.robot_description(*description,
                                                                time.monotonic_ns())
                with self._rig_lock:
                    alignments, self._rig_inbox = self._rig_inbox, []
                for alignment in alignments:
                    outcomes += self.recorder.rig_message(alignment, time.monotonic_ns())
                if served.lost is not None:
                    lost = served.lost
                    outcomes += self.recorder.dropped(served.device, lost.count,
                                                      lost.last_pub_ns, lost.event)
                if isinstance(served.entry, Item):
                    outcomes += self._take(served.entry.msg, served.entry.event)
                elif isinstance(served.entry, Forget):
                    self.recorder.forget(served.device)
                outcomes += self.recorder.poll(time.monotonic_ns(), self._queues.queued())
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
            if (isinstance(outcome, Ack) and outcome.payload['status'] == 'recording'
                    and not self.has_robot_description and not self._said_no_description):
                self._said_no_description = True
                self.get_logger().info(f'no {topics.ROBOT_DESCRIPTION} received (is a '
                                       'validator running?): episodes get no robot link TF '
                                       'until one arrives')
            if isinstance(outcome, Saved):
                self._announce(outcome.record)
            messages = ({outcome.device: outcome.payload} if isinstance(outcome, Ack)
                        else outcome.replays)
            with self._pub_lock:
                for device, payload in messages.items():
                    dev = self._devices.get(device)
                    pub = None if dev is None else (
                        dev.ack if isinstance(outcome, Ack) else dev.replay)
                    if pub is not None:
                        pub.publish(json_to_msg(payload))

    def _publish_status(self) -> None:
        """``/dataset/status``: episodes, hours, disk use and free disk of the root, and
        how many more devices the topic cap leaves room for (the bridge refuses a new
        device's hello when none, rather than have it go unrecorded)."""
        used = sum(d.budget() for d in self._devices.values())
        recording = {'topics': used, 'max_topics': self.config.max_topics,
                     'devices_room': max(0, self.config.max_topics - used) // len(RECORDED)}
        try:
            self._status_pub.publish(json_to_msg({**self._usage.measure(),
                                                  'recording': recording}))
        except OSError as exc:
            self.get_logger().warning(f'cannot measure {self.root.root}: {exc}',
                                      throttle_duration_sec=60.0)

    def _announce(self, record: EpisodeRecord) -> None:
        """``/dataset/episodes``: the episode, with where its bytes can be fetched."""
        self._episodes_pub.publish(json_to_msg({**record.announcement(), **self.source}))

    def destroy_node(self) -> None:
        """Finish open episodes, stop the disk thread and give the data root back."""
        self._worker.stop(30.0)
        if self.server is not None:
            self.server.stop()
        self.root.release()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the dataset writer."""
    run_node(DatasetWriterNode, args)


if __name__ == '__main__':
    main()
