"""bag_replay: plays recorded episodes back onto the device topics (offline PI, debugging).

With the phone streams replayed, the validator and inference run on a recorded session as
they do on a live phone. Timing follows the recorded publish times (divided by ``rate``);
with ``remap_stamps`` every ``builtin_interfaces/Time`` in a message (header stamps, the
stamps of a Path's poses...) is moved so that the recording happens now; without it the
recorded bytes are published unchanged. At each episode's start the latched
``/<device>/session`` of its devices is published from the episode's metadata (a rig take's
two devices as its left and right arm), and a rig take's recorded world alignment
(``/rig/<rig>/right_world_in_left`` and ``/rig/<rig>/alignment``, latched) at its recorded
times, so a replayed rig episode is a rig again, in the worlds it was recorded in. Renamed to
one ``device``, an episode is no rig: its rig topics are not played.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from robopocket_ros.dataset import EpisodeMeta, EpisodeReader
from robopocket_ros.dataset.reading.replay import (
    DEFAULT_EXCLUDE,
    StampMap,
    is_latched,
    played,
    replay_sources,
    retarget,
    schedule,
)
from robopocket_ros.dataset.recording.tf import DERIVED_TOPICS
from robopocket_ros.domain.events import Arm
from robopocket_ros.nodes.kit.errors import ParameterError
from robopocket_ros.nodes.kit.graph import message_class
from robopocket_ros.nodes.kit.parameters import declare_config
from robopocket_ros.nodes.kit.qos import LATCHED, STREAM_PUB, mirror, qos_from_rosbags
from robopocket_ros.nodes.kit.runner import run_node
from robopocket_ros.nodes.kit.worker import NodeWorker
from robopocket_ros.util.config_meta import setting
from robopocket_ros.wire import topics
from robopocket_ros.wire.session import SessionMeta

NODE_NAME = 'bag_replay'


@dataclass
class BagReplayConfig:
    """Parameters of the bag_replay node (defaults in config/bag_replay.yaml)."""

    path: str = setting('', 'An episode bag, a data root, or a directory of episode bags')
    rate: float = setting(1.0, 'Playback speed factor (2.0 plays twice as fast)',
                          range=(0.01, 100.0))
    loop: bool = setting(False, 'Start again from the first episode after the last (set to '
                         'false while looping: stop after the last episode)')
    start_offset_s: float = setting(0.0, 'Skip this much of the start of every episode (s)',
                                    range=(0.0, 86400.0))
    remap_stamps: bool = setting(True, 'Rewrite message stamps so the recording happens now')
    device: str = setting('', "Publish under this device name instead of the recorded one "
                          "('' = as recorded)")
    exclude: list[str] = setting(list(DEFAULT_EXCLUDE), 'Per-device topics not played (a '
                                 'trailing / excludes every topic under it)')
    delay_s: float = setting(0.5, 'Wait this long after start-up before the first message, so '
                             'that subscribers can connect (s)', range=(0.0, 3600.0))
    wait_for_subscribers: int = setting(
        0, 'Before playing, wait until every stream topic played has this many subscribers '
        'matched (0: do not wait; the subscribers of offline PI: the inference node and a '
        'dataset writer are 2)', range=(0, 1000))
    wait_timeout_s: float = setting(30.0, 'Give up waiting for subscribers after this long '
                                    'and play anyway, naming the topics short of them (s)',
                                    range=(0.0, 3600.0))
    ack_timeout_s: float = setting(5.0, 'After the last message, wait up to this long for '
                                   "every matched subscriber to acknowledge what was "
                                   'published (reliable topics) before the summary and exit '
                                   '(s)', range=(0.0, 3600.0))
    exit_when_done: bool = setting(True, 'Shut down after the last message (when not looping)')


def remap_stamps(msg: Any, remap: Callable[[int], int]) -> Any:
    """Rewrite every builtin_interfaces/Time inside ``msg`` (in place) with ``remap`` of its
    nanoseconds; returns ``msg``."""
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if isinstance(value, Time):
            ns = remap(value.sec * 1_000_000_000 + value.nanosec)
            value.sec, value.nanosec = divmod(max(ns, 0), 1_000_000_000)
        elif hasattr(value, 'get_fields_and_field_types'):
            remap_stamps(value, remap)
        elif isinstance(value, list) and value and hasattr(value[0],
                                                           'get_fields_and_field_types'):
            for item in value:
                remap_stamps(item, remap)
    return msg


def episode_sessions(meta: EpisodeMeta, device: str = '') -> list[SessionMeta]:
    """The sessions of an episode's devices: a rig take's two as its left and right arm,
    else its one device as recorded; published under ``device``, one device alone."""
    if device:
        return [SessionMeta(device, user=meta.user)]
    if meta.rig and len(meta.devices) == 2:
        arms: tuple[Arm, Arm] = ('left', 'right')     # devices: [left, right] (dataset.md)
        return [SessionMeta(name, meta.rig, arm, meta.user)
                for name, arm in zip(meta.devices, arms, strict=True)]
    return [SessionMeta(meta.device, meta.rig, meta.arm, meta.user)]


def publisher_qos(topic: str, offered: list[Any]) -> QoSProfile:
    """Publish as recorded: latched if it was transient local (or, with no QoS recorded, if
    it is latched state: camera_info, robot_base, a rig's alignment...), best effort if it
    was."""
    if not offered and is_latched(topic):
        return LATCHED
    return mirror([qos_from_rosbags(q) for q in offered], STREAM_PUB)


class BagReplayNode(Node):
    """Publishes the messages of recorded episodes at their recorded pace."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self.config = cfg = declare_config(self, BagReplayConfig, live={'loop'},
                                           apply=self._reconfigure)
        if not cfg.path:
            raise ParameterError('bag_replay needs the parameter path (an episode bag or a '
                                 'directory of them)')
        self.sources = replay_sources(cfg.path)
        if not self.sources:
            raise ParameterError(f'no episode bags under {cfg.path}')
        self._pubs: dict[str, Publisher] = {}
        self._sessions: dict[str, Publisher] = {}
        derived: set[str] = set()
        for bag in self.sources:
            with EpisodeReader(bag) as reader:
                for session in episode_sessions(reader.meta, cfg.device):
                    self._session_publisher(session.device)
                for topic, (msgtype, _) in reader.topics().items():
                    if played(topic, reader.meta, cfg.exclude, cfg.device):
                        self._publisher(retarget(topic, cfg.device), msgtype,
                                        reader.offered_qos().get(topic, []))
                    elif topic in DERIVED_TOPICS:
                        derived.add(topic)
        if derived:
            self.get_logger().info(f'not played: {", ".join(sorted(derived))} (TF the writer '
                                   'derived from tcp_pose, robot_base and camera/tcp_to_camera)')
        self._streams = {t for t, pub in self._pubs.items()
                         if pub.qos_profile.durability != LATCHED.durability}
        self.published = 0
        self.published_by_topic: dict[str, int] = dict.fromkeys(self._pubs, 0)
        self.summary: list[str] = []
        """Per topic after the replay: messages, subscribers, acknowledged or not."""
        self.done = threading.Event()
        self._worker = NodeWorker(self.get_logger(), 'bag-replay', lambda _: self._play())
        self._stop = self._worker.stopping
        self.get_logger().info(f'playing {len(self.sources)} episode(s) from {cfg.path} at '
                               f'{cfg.rate}x{" in a loop" if cfg.loop else ""}')
        self._worker.start()

    def _reconfigure(self, config: BagReplayConfig) -> None:
        self.config = config  # _play reads loop after the last episode of each pass

    def _publisher(self, topic: str, msgtype: str, offered: list[Any]) -> Publisher:
        pub = self._pubs.get(topic)
        if pub is None:
            pub = self.create_publisher(message_class(msgtype), topic,
                                        publisher_qos(topic, offered))
            self._pubs[topic] = pub
        return pub

    def _session_publisher(self, device: str) -> Publisher:
        pub = self._sessions.get(device)
        if pub is None:
            pub = self.create_publisher(String, topics.device_topic(device, topics.SESSION),
                                        LATCHED)
            self._sessions[device] = pub
        return pub

    def _play(self) -> None:
        cfg = self.config
        try:
            if self._stop.wait(cfg.delay_s) or not self._wait_for_subscribers():
                return
            while not self._stop.is_set():
                for bag in self.sources:
                    self._play_episode(bag)
                    if self._stop.is_set():
                        break
                if not self.config.loop:
                    break
            self._summarise()
        except Exception as exc:  # a broken bag ends the replay with a clear message
            self.get_logger().error(f'replay failed: {type(exc).__name__}: {exc}')
        finally:
            self.done.set()
            self.get_logger().info(f'replay finished: {self.published} messages')
            if cfg.exit_when_done and not self._stop.is_set():
                self.context.try_shutdown()

    def _short_of_subscribers(self) -> dict[str, int]:
        """The stream topics with fewer matched subscribers than asked for, with theirs."""
        want = self.config.wait_for_subscribers
        counts = {t: self._pubs[t].get_subscription_count() for t in sorted(self._streams)}
        return {t: n for t, n in counts.items() if n < want}

    def _wait_for_subscribers(self) -> bool:
        """Wait (``wait_for_subscribers``, ``wait_timeout_s``) until the stream topics have
        their subscribers, saying what it waits for and how it ended; False: stopped."""
        want, timeout = self.config.wait_for_subscribers, self.config.wait_timeout_s
        if not want or not self._streams:
            return True
        self.get_logger().info(f'waiting up to {timeout:g} s for {want} subscriber(s) on each '
                               f'of {len(self._streams)} topics')
        started = time.monotonic()
        while short := self._short_of_subscribers():
            if time.monotonic() - started >= timeout:
                named = ', '.join(f'{t} ({n})' for t, n in list(short.items())[:5])
                self.get_logger().warning(
                    f'playing without all subscribers after {timeout:g} s: {len(short)} '
                    f'topic(s) have fewer than {want}: {named}'
                    + (' …' if len(short) > 5 else ''))
                return True
            if self._stop.wait(0.05):
                return False
        self.get_logger().info(f'every topic has {want} subscriber(s) after '
                               f'{time.monotonic() - started:.1f} s: playing')
        return True

    def _summarise(self) -> None:
        """After the last message: wait (``ack_timeout_s``) for every subscriber of every
        reliable topic to acknowledge, then log per topic what was published, to how many
        subscribers, and whether they all acknowledged it."""
        deadline = time.monotonic() + self.config.ack_timeout_s
        lines = []
        for topic in sorted(t for t, n in self.published_by_topic.items() if n):
            pub = self._pubs[topic]
            subscribers = pub.get_subscription_count()
            left = max(0.0, deadline - time.monotonic())
            reliable = pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
            acked = (reliable and subscribers > 0
                     and pub.wait_for_all_acked(Duration(seconds=left)))
            state = ('all acknowledged' if acked else 'best effort: not acknowledged'
                     if not reliable else 'no subscriber' if not subscribers
                     else f'NOT all acknowledged within {self.config.ack_timeout_s:g} s')
            lines.append(f'  {topic}: {self.published_by_topic[topic]} messages, '
                         f'{subscribers} subscriber(s), {state}')
        self.summary = lines
        self.get_logger().info('replay summary:\n' + '\n'.join(lines))

    def _play_episode(self, bag: Any) -> None:
        cfg = self.config
        with EpisodeReader(bag) as reader:
            for session in episode_sessions(reader.meta, cfg.device):
                self._session_publisher(session.device).publish(String(data=session.to_json()))
            qos = reader.offered_qos()
            start = time.monotonic_ns()
            wall0 = time.time_ns()
            stamp_map: StampMap | None = None
            for item in schedule(reader, cfg.rate, cfg.start_offset_s, cfg.exclude,
                                 cfg.device):
                msg = item.message
                pub = self._publisher(retarget(msg.topic, cfg.device), msg.msgtype,
                                      qos.get(msg.topic, []))
                payload: Any = msg.data
                if cfg.remap_stamps:
                    stamp_map = stamp_map or StampMap(item.origin_ns, wall0, cfg.rate)
                    payload = remap_stamps(
                        deserialize_message(msg.data, message_class(msg.msgtype)), stamp_map)
                delay = start + item.due_ns - time.monotonic_ns()
                if delay > 0 and self._stop.wait(delay / 1e9):
                    return
                pub.publish(payload)
                self.published += 1
                topic = retarget(msg.topic, cfg.device)
                self.published_by_topic[topic] = self.published_by_topic.get(topic, 0) + 1

    def destroy_node(self) -> None:
        """Stop playing."""
        self._worker.stop(5.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the bag replay."""
    run_node(BagReplayNode, args)


if __name__ == '__main__':
    main()
