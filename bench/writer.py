"""Dataset writer cost: recording throughput, finalise time after stop, replay timing.

1. Throughput (open to last write; finalising is measured in 2): frames/s of an 80 KB
   JPEG CompressedImage + PoseStamped + gripper JointState (CDR bytes as received) through
   the episode writer (``EpisodeWriter``: MCAP, QoS, frame/verdict bookkeeping, a flush
   every 30 frames as the node does once a second), next to a bare rosbags ``Writer``
   writing the same bytes in the same run.
   Goal: ≥ 0.8× the bare writer. Also end to end: the same frames published as fast as DDS
   takes them to a ``dataset_writer`` node in this process, until it has saved them all.
2. Finalise: a 60 s episode (1800 frames, ~150 MB) recorded, then the time from the
   writer's stop to the episode being in ``episodes/`` and the index (``finish``), and to
   the ack + replay trajectory being ready (the node's path, which reads the poses back).
   Goal: ≤ 1 s.
3. Replay timing: a 5 s episode played by ``bag_replay`` to a subscriber in this process;
   error of each message's receive time relative to the first, against its recorded
   spacing. Goal: within 5 ms.

    .venv/bin/python bench/writer.py [--frames 900] [--finalise-frames 1800] [--repeats 5]

Prints a table, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

from rclpy.serialization import serialize_message  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402

from robopocket_ros.dataset import DataRoot, EpisodeMeta  # noqa: E402
from robopocket_ros.dataset.cdr import TYPESTORE  # noqa: E402
from robopocket_ros.dataset.recording.recorder import Incoming, Recorder  # noqa: E402
from robopocket_ros.domain.events import EpisodeEvent  # noqa: E402
from robopocket_ros.geometry import matrix_from_pose7  # noqa: E402
from robopocket_ros.msg_adapters.gripper import gripper_to_msg  # noqa: E402
from robopocket_ros.msg_adapters.image import compressed_to_msg  # noqa: E402
from robopocket_ros.msg_adapters.pose import pose_stamped_to_msg  # noqa: E402
from robopocket_ros.wire.topics import GRIPPER, IMAGE, TCP_POSE, device_topic  # noqa: E402

DEV = 'pocket_left'
PERIOD = 33_333_333
JPEG_BYTES = 80_000
TYPES = {IMAGE: 'sensor_msgs/msg/CompressedImage', TCP_POSE: 'geometry_msgs/msg/PoseStamped',
         GRIPPER: 'sensor_msgs/msg/JointState'}


def payload() -> bytes:
    """80 KB of JPEG-framed noise (the writer never decodes it)."""
    rng = np.random.default_rng(0)
    return b'\xff\xd8\xff' + rng.integers(0, 256, JPEG_BYTES - 5, dtype=np.uint8).tobytes() + \
        b'\xff\xd9'


def frames(n: int, t0: int) -> list[list[tuple[str, str, bytes, int]]]:
    """``n`` phone frames as (name, msgtype, CDR bytes, stamp)."""
    jpeg = payload()
    out = []
    for i in range(n):
        stamp = t0 + i * PERIOD
        pose = matrix_from_pose7([0.001 * i, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0])
        out.append([
            (IMAGE, TYPES[IMAGE], serialize_message(compressed_to_msg(jpeg, stamp, 'cam')),
             stamp),
            (TCP_POSE, TYPES[TCP_POSE],
             serialize_message(pose_stamped_to_msg(pose, stamp, 'world')), stamp),
            (GRIPPER, TYPES[GRIPPER], serialize_message(gripper_to_msg(0.05, stamp)), stamp),
        ])
    return out


def bare_rosbags(path: Path,
                 data: list[list[tuple[str, str, bytes, int]]]) -> tuple[float, float]:
    """(wall, CPU) seconds for a bare rosbags Writer to take every message (open to last
    write)."""
    start, cpu = time.perf_counter(), time.process_time()
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns: dict[str, Any] = {}
    for frame in data:
        for name, msgtype, raw, stamp in frame:
            conn = conns.get(name)
            if conn is None:
                conn = conns[name] = writer.add_connection(device_topic(DEV, name), msgtype,
                                                           typestore=TYPESTORE)
            writer.write(conn, stamp, raw)
    took = time.perf_counter() - start, time.process_time() - cpu
    writer.close()
    shutil.rmtree(path)
    return took


def episode_writer(root: DataRoot, episode_id: str, data: list[list[tuple[str, str, bytes, int]]],
                   ) -> tuple[float, float, float]:
    """(wall and CPU seconds to record, seconds to finish) through the episode writer."""
    start, cpu = time.perf_counter(), time.process_time()
    writer = root.begin(EpisodeMeta(episode_id=episode_id, device=DEV,
                                    start_ns=data[0][0][3]))
    for i, frame in enumerate(data):
        for name, msgtype, raw, stamp in frame:
            writer.write(device_topic(DEV, name), msgtype, raw, stamp)
        if i % 30 == 29:
            writer.flush(sync=False)
    recorded, recorded_cpu = time.perf_counter() - start, time.process_time() - cpu
    stop = time.perf_counter()
    writer.finish('complete', data[-1][0][3])
    return recorded, recorded_cpu, time.perf_counter() - stop


def recorder_finalise(root: DataRoot, data: list[list[tuple[str, str, bytes, int]]]) -> float:
    """Seconds from a stop's grace end to the Saved outcome (ack + replay) of the Recorder."""
    rec = Recorder(root, grace_ns=0)
    t0 = data[0][0][3]

    def event(action: str, stamp: int) -> tuple[EpisodeEvent, Incoming]:
        ev = EpisodeEvent(action=action, episode='bench', device=DEV, stamp_ns=stamp)  # type: ignore[arg-type]
        return ev, Incoming(DEV, 'episode', device_topic(DEV, 'episode'),
                            'std_msgs/msg/String', serialize_message(_string(ev.to_json())),
                            stamp)

    rec.event(*event('start', t0 - 1), time.monotonic_ns())
    for i, frame in enumerate(data):
        for name, msgtype, raw, stamp in frame:
            rec.message(Incoming(DEV, name, device_topic(DEV, name), msgtype, raw, stamp),
                        time.monotonic_ns())
        if i % 30 == 29:
            rec.poll(time.monotonic_ns())
    rec.event(*event('stop', data[-1][0][3] + 1), time.monotonic_ns())
    start = time.perf_counter()
    outcomes = rec.poll(time.monotonic_ns())
    took = time.perf_counter() - start
    assert len(outcomes) == 2, outcomes
    return took


def _string(text: str) -> Any:
    from std_msgs.msg import String

    return String(data=text)


def node_end_to_end(tmp: Path, data: list[list[tuple[str, str, bytes, int]]]) -> float:
    """Frames/s from the first publish until a dataset_writer node has saved all of them."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    sys.path.insert(0, str(ROOT / 'test'))
    from conftest import spinning
    from writer_rig import FakeBridge, writer_node

    from robopocket_ros.msg_adapters.gripper import gripper_to_msg as grip
    from robopocket_ros.msg_adapters.image import compressed_to_msg as img
    from robopocket_ros.msg_adapters.pose import pose_stamped_to_msg as pose_msg

    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '77')))
    executor = SingleThreadedExecutor(context=context)
    bridge = FakeBridge(context, extras=())
    writer = writer_node(context, tmp / 'node')
    jpeg = payload()
    try:
        with spinning(executor, bridge.node, writer):
            deadline = time.monotonic() + 20
            while not bridge.writer_matched() and time.monotonic() < deadline:
                time.sleep(0.05)
            start_ns = time.time_ns()
            bridge.event('start', 'bench', start_ns)
            start = time.perf_counter()
            for i in range(len(data)):
                stamp = start_ns + (i + 1) * PERIOD
                bridge.image.publish(img(jpeg, stamp, 'cam'))
                bridge.tcp_pose.publish(pose_msg(np.eye(4), stamp, 'world'))
                bridge.gripper.publish(grip(0.05, stamp))
                if i % 50 == 49:
                    time.sleep(0.001)  # let the executor thread take its share
            bridge.event('stop', 'bench', time.time_ns())
            deadline = time.monotonic() + 120
            while not bridge.announced and time.monotonic() < deadline:
                time.sleep(0.01)
            took = time.perf_counter() - start
            got = bridge.announced[0]['frames'] if bridge.announced else 0
    finally:
        writer.destroy_node()
        executor.shutdown()
        context.try_shutdown()
    if got != len(data):
        print(f'warning: the node saved {got} of {len(data)} frames')
    return got / took


def replay_timing(tmp: Path) -> tuple[float, float, float, int]:
    """p50, p95, max receive-time error (ms) of a 5 s episode played by bag_replay."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    sys.path.insert(0, str(ROOT / 'test'))
    from conftest import spinning

    from robopocket_ros.dataset import EpisodeReader
    from robopocket_ros.nodes.bag_replay import BagReplayNode
    from robopocket_ros.nodes.kit.qos import RECORD_SUB

    root = DataRoot(tmp / 'replay')
    root.acquire()
    data = frames(150, time.time_ns())
    writer = root.begin(EpisodeMeta(episode_id='replay', device=DEV, start_ns=data[0][0][3]))
    for frame in data:
        for name, msgtype, raw, stamp in frame:
            writer.write(device_topic(DEV, name), msgtype, raw, stamp)
    record = writer.finish('complete', data[-1][0][3])
    root.release()
    with EpisodeReader(record) as reader:
        logs = {t: [m.log_ns for m in reader.messages([t])] for t in reader.topics()}
    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '78')))
    executor = SingleThreadedExecutor(context=context)
    listener = Node('listener', context=context)
    got: dict[str, list[int]] = {t: [] for t in logs}
    lock = threading.Lock()

    def keep(topic: str) -> Any:
        def cb(_: bytes) -> None:
            with lock:
                got[topic].append(time.monotonic_ns())
        return cb

    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CompressedImage, JointState

    classes = {IMAGE: CompressedImage, TCP_POSE: PoseStamped, GRIPPER: JointState}
    for name, cls in classes.items():
        topic = device_topic(DEV, name)
        listener.create_subscription(cls, topic, keep(topic), RECORD_SUB, raw=True)
    with spinning(executor, listener):
        node = BagReplayNode(context=context, parameter_overrides=[
            Parameter('path', value=str(record.path)), Parameter('exit_when_done', value=False),
            Parameter('remap_stamps', value=False), Parameter('delay_s', value=1.5)])
        node.done.wait(60)
        time.sleep(0.5)
        node.destroy_node()
    executor.shutdown()
    context.try_shutdown()
    lags = np.asarray([rx_ns - log_ns for topic, rx in got.items()
                       for log_ns, rx_ns in zip(logs[topic], rx, strict=False)], dtype=np.float64)
    # relative timing: each message's lag against the typical lag (the clocks differ)
    arr = np.abs(lags - np.median(lags)) / 1e6
    return (float(np.percentile(arr, 50)), float(np.percentile(arr, 95)), float(arr.max()),
            sum(len(v) for v in got.values()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--frames', type=int, default=900)
    parser.add_argument('--finalise-frames', type=int, default=1800)
    parser.add_argument('--repeats', type=int, default=5)
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix='bench-writer-'))
    try:
        data = frames(args.frames, 1_700_000_000_000_000_000)
        root = DataRoot(tmp / 'data')
        root.acquire()
        bare_runs, ours = [], []
        for i in range(args.repeats):  # interleaved, either first, best of N: shared machine
            if i % 2:
                ours.append(episode_writer(root, f'ours{i}', data))
            bare_runs.append(bare_rosbags(tmp / f'bare{i}', data))
            if not i % 2:
                ours.append(episode_writer(root, f'ours{i}', data))
        bare_fps = args.frames / min(w for w, _ in bare_runs)
        ours_fps = args.frames / min(w for w, _, _ in ours)
        bare_cpu_fps = args.frames / min(c for _, c in bare_runs)
        ours_cpu_fps = args.frames / min(c for _, c, _ in ours)
        long = frames(args.finalise_frames, 1_800_000_000_000_000_000)
        _, _, finish_s = episode_writer(root, 'long', long)
        saved_s = recorder_finalise(root, long)
        size_mb = sum(p.stat().st_size for p in (root.episodes_dir / 'long').iterdir()) / 1e6
        root.release()
        shutil.rmtree(root.episodes_dir)
        node_fps = node_end_to_end(tmp, data)
        p50, p95, worst, count = replay_timing(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f'{"measure":58s} {"value":>10s}')
    print(f'{"bare rosbags Writer, frames/s (80 KB JPEG + pose + gripper)":58s} {bare_fps:10.0f}')
    print(f'{"EpisodeWriter (flush each 30 frames), frames/s":58s} {ours_fps:10.0f}')
    print(f'{"  ratio to bare rosbags (wall)":58s} {ours_fps / bare_fps:10.2f}')
    print(f'{"bare rosbags Writer, frames per CPU second":58s} {bare_cpu_fps:10.0f}')
    print(f'{"EpisodeWriter, frames per CPU second":58s} {ours_cpu_fps:10.0f}')
    print(f'{"  ratio to bare rosbags (CPU)":58s} {ours_cpu_fps / bare_cpu_fps:10.2f}')
    print(f'{"dataset_writer node over DDS, end to end, frames/s":58s} {node_fps:10.0f}')
    print(f'{f"finish() of a {args.finalise_frames}-frame episode ({size_mb:.0f} MB), s":58s} '
          f'{finish_s:10.3f}')
    print(f'{"  stop grace end -> ack + replay ready (node path), s":58s} {saved_s:10.3f}')
    print(f'{f"replay timing error p50 / p95 / max ms ({count} msgs)":58s} '
          f'{p50:.2f} / {p95:.2f} / {worst:.2f}')
    print(json.dumps({
        'bench': 'dataset_writer', 'bare_rosbags_fps': round(bare_fps, 1),
        'episode_writer_fps': round(ours_fps, 1), 'ratio': round(ours_fps / bare_fps, 3),
        'bare_rosbags_cpu_fps': round(bare_cpu_fps, 1),
        'episode_writer_cpu_fps': round(ours_cpu_fps, 1),
        'cpu_ratio': round(ours_cpu_fps / bare_cpu_fps, 3),
        'node_end_to_end_fps': round(node_fps, 1), 'finalise_frames': args.finalise_frames,
        'finalise_mb': round(size_mb, 1), 'finish_s': round(finish_s, 3),
        'saved_with_replay_s': round(saved_s, 3), 'replay_err_p50_ms': round(p50, 2),
        'replay_err_p95_ms': round(p95, 2), 'replay_err_max_ms': round(worst, 2),
    }))


if __name__ == '__main__':
    main()
