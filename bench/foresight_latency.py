"""Foresight round trip: phone client → bridge → inference → bridge → phone, vs bare model.

Runs the real phone bridge and inference node as separate processes (as `robopocket up`
does) with the default policy (PolicyConfig(): 96 px ResNet-18-style GroupNorm encoder,
U-Net (64, 128, 256), 16 DDIM steps; random weights: timing does not depend on them), and
reference phone clients over a real WebSocket. Each phone runs closed loop: send a frame
(640×480 JPEG), wait for its foresight, repeat. The inference node uses the pose rule with
a 1 m reach, so every frame that arrives while no query is out fires one: each foresight
answers the frame just sent. The bare model time (Policy.predict on a prepared observation)
is measured in this process first, with the same torch thread count.

    .venv/bin/python bench/foresight_latency.py [--samples 40] [--phones 4] [--device cuda]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from robopocket_ros.camera import CameraModel  # noqa: E402
from robopocket_ros.observation import (  # noqa: E402
    Observation,
    TimedFrame,
    build_observation,
    encode_jpeg,
)
from robopocket_ros.phone import PhoneClient  # noqa: E402
from robopocket_ros.policy import (  # noqa: E402
    Checkpoint,
    DiffusionModel,
    DiffusionPolicy,
    Normalizer,
    PolicyConfig,
)
from robopocket_ros.wire.topics import GRIPPER_STROKE_M  # noqa: E402

TOKEN = 'bench-token'
CAMERA = CameraModel('fisheye', 640, 480, 300.0, 300.0, 320.0, 240.0, (0.1, 0.01, 0.0, 0.0))
CAMERA_POSE = (0.1, 1.3, -0.4, 0.0, 0.0, 0.0, 1.0)


def scene_jpeg() -> bytes:
    """A 640×480 JPEG with smooth shading and shapes (about the size of a real frame)."""
    import cv2

    y, x = np.mgrid[0:480, 0:640]
    img = np.stack([x * 255 // 640, y * 255 // 480, (x + y) * 255 // 1120], -1).astype(np.uint8)
    rng = np.random.default_rng(0)
    for _ in range(12):
        c = tuple(int(v) for v in rng.integers(0, 256, 3))
        cv2.rectangle(img, tuple(int(v) for v in rng.integers(0, 600, 2)),
                      tuple(int(v) for v in rng.integers(40, 640, 2)), c, -1)
    img = (img.astype(np.int16) + rng.integers(-12, 12, img.shape)).clip(0, 255)
    return encode_jpeg(img.astype(np.uint8), 85)


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float('nan')


def default_checkpoint(path: Path, device: str) -> tuple[Checkpoint, DiffusionPolicy]:
    cfg = PolicyConfig()
    torch.manual_seed(0)
    model = DiffusionModel(cfg)
    low, high = np.full(10, -0.1), np.full(10, 0.1)
    low[3:9], high[3:9] = -1.0, 1.0
    low[9], high[9] = 0.0, GRIPPER_STROKE_M
    norm = Normalizer.fit(low, high, np.zeros(cfg.low_dim_size), np.ones(cfg.low_dim_size))
    ckpt = Checkpoint(cfg, norm, model.state_dict(), 'bench-default')
    ckpt.save(path, include_training=False)
    return ckpt, DiffusionPolicy(model, norm, ckpt.version, device)


def bare_model(policy: DiffusionPolicy, jpeg: bytes, samples: int, phones: int
               ) -> dict[str, float]:
    frame = TimedFrame(stamp_ns=0, tcp_pose=np.eye(4), gripper_width=0.04, jpeg=jpeg)
    obs_times, one, many = [], [], []
    obs: Observation = build_observation(policy.config.observation, frame)
    for i in range(samples + 3):
        t0 = time.perf_counter()
        obs = build_observation(policy.config.observation, frame)
        t1 = time.perf_counter()
        policy.predict([obs])
        t2 = time.perf_counter()
        if i >= 3:
            obs_times.append((t1 - t0) * 1e3)
            one.append((t2 - t1) * 1e3)
    for i in range(max(5, samples // 2) + 2):
        t0 = time.perf_counter()
        policy.predict([obs] * phones)
        if i >= 2:
            many.append((time.perf_counter() - t0) * 1e3)
    return {'obs_ms': statistics.median(obs_times), 'model_p50_ms': percentile(one, 50),
            'model_p95_ms': percentile(one, 95), 'batch_ms': statistics.median(many)}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return int(sock.getsockname()[1])


class MetaListener:
    """Collects every device's foresight/meta over DDS (the node's own model time)."""

    def __init__(self, domain_id: int, devices: list[str]) -> None:
        import threading

        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from std_msgs.msg import String

        from nodes.qos import EVENTS

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node('foresight_bench', context=self.context)
        self.metas: list[dict[str, object]] = []
        for device in devices:
            self.node.create_subscription(
                String, f'/{device}/foresight/meta',
                lambda m: self.metas.append(json.loads(m.data)), EVENTS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def model_ms(self, batch: int | None = None) -> list[float]:
        return [float(m['extra']['model_ms']) for m in self.metas  # type: ignore[index]
                if batch is None or m['extra']['batch'] == batch]  # type: ignore[index]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def start_nodes(ckpt: Path, port: int, threads: int, log_dir: Path, domain_id: int,
                device: str) -> list[subprocess.Popen[bytes]]:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('ROS_LOG_DIR', str(log_dir))
    cmds = {
        'phone_bridge': ['-p', 'bridge.host:=127.0.0.1', '-p', f'bridge.port:={port}', '-p',
                         f'bridge.token:={TOKEN}'],
        'inference': ['-p', f'checkpoint:={ckpt}', '-p', f'device:={device}', '-p',
                      'rules.policy:=pose', '-p', 'rules.reach_distance_m:=1.0', '-p',
                      f'torch_threads:={threads}', '-p', 'discovery_period_s:=0.1'],
    }
    procs = []
    for name, params in cmds.items():
        out = open(log_dir / f'{name}.log', 'wb')
        procs.append(subprocess.Popen(
            [sys.executable, '-m', f'nodes.{name}', '--ros-args', *params], cwd=ROOT,
            env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True))
    return procs


def stop_nodes(procs: list[subprocess.Popen[bytes]]) -> None:
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


async def connect(port: int, device: str, timeout: float = 60.0) -> PhoneClient:
    deadline = time.monotonic() + timeout
    while True:
        client = PhoneClient(f'ws://127.0.0.1:{port}/v1', TOKEN, device, CAMERA)
        try:
            await client.connect()
            return client
        except (OSError, Exception):
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.5)


async def first_foresight(client: PhoneClient, jpeg: bytes, timeout: float = 90.0) -> None:
    """Send frames until the first foresight comes (device discovery, model loading), then
    drop any extra answers."""
    deadline = time.monotonic() + timeout
    while True:
        await client.send_frame(CAMERA_POSE, gripper_width=0.04, image=jpeg)
        try:
            await asyncio.wait_for(client.foresight.get(), 1.0)
            break
        except TimeoutError:
            if time.monotonic() > deadline:
                raise
    await asyncio.sleep(1.0)
    while not client.foresight.empty():
        client.foresight.get_nowait()


async def closed_loop(client: PhoneClient, jpeg: bytes, count: int, warmup: int
                      ) -> tuple[list[float], list[float], float, int]:
    """Send a frame, wait for its foresight, ``count`` times after ``warmup``; a frame with
    no answer within 5 s counts as lost (best-effort streams may drop one)."""
    await first_foresight(client, jpeg)
    rtts, server = [], []
    start, lost = 0.0, 0
    for i in range(count + warmup):
        if i == warmup:
            start = time.perf_counter()
        t0 = time.perf_counter()
        await client.send_frame(CAMERA_POSE, gripper_width=0.04, image=jpeg)
        try:
            foresight = await asyncio.wait_for(client.foresight.get(), 5.0)
        except TimeoutError:
            lost += 1
            continue
        if i >= warmup:
            rtts.append((time.perf_counter() - t0) * 1e3)
            server.append(float(foresight.server_latency_ms))
    return rtts, server, time.perf_counter() - start, lost


async def run_phones(port: int, jpeg: bytes, phones: int, count: int
                     ) -> tuple[list[float], list[float], float, int, int]:
    clients = [await connect(port, f'bench_{phones}_{i}') for i in range(phones)]
    try:
        results = await asyncio.gather(*(closed_loop(c, jpeg, count, 3) for c in clients))
    finally:
        for c in clients:
            await c.close()
    rtts = [r for res in results for r in res[0]]
    server = [s for res in results for s in res[1]]
    elapsed = max(res[2] for res in results)
    return rtts, server, elapsed, len(rtts), sum(res[3] for res in results)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--samples', type=int, default=40, help='round trips per phone')
    parser.add_argument('--phones', type=int, default=4, help='phones in the batched run')
    parser.add_argument('--device', choices=('cpu', 'cuda'), default='cpu')
    parser.add_argument('--threads', type=int, default=1,
                        help='torch threads, for the bare model and the node')
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    jpeg = scene_jpeg()
    with tempfile.TemporaryDirectory(prefix='foresight-bench-') as tmp:
        tmp_path = Path(tmp)
        ckpt_path = tmp_path / 'default.ckpt'
        ckpt, policy = default_checkpoint(ckpt_path, args.device)
        bare = bare_model(policy, jpeg, args.samples, args.phones)
        del policy
        port = free_port()
        domain_id = random.SystemRandom().randrange(1, 230)
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        listener = MetaListener(domain_id, ['bench_1_0'] + [
            f'bench_{args.phones}_{i}' for i in range(args.phones)])
        procs = start_nodes(ckpt_path, port, args.threads, tmp_path, domain_id, args.device)
        try:
            one = asyncio.run(run_phones(port, jpeg, 1, args.samples))
            node_one = listener.model_ms(batch=1)
            many = asyncio.run(run_phones(port, jpeg, args.phones, args.samples))
        finally:
            stop_nodes(procs)
            listener.close()
    rtt1, srv1, el1, n1, lost1 = one
    rttn, _, eln, nn, lostn = many
    p50, p95 = percentile(rtt1, 50), percentile(rtt1, 95)
    overhead = p50 - bare['model_p50_ms']
    in_node = percentile(node_one, 50)
    system = p50 - in_node
    thr1, thrn = n1 / el1, nn / eln
    rows = [
        ('bare model, batch 1 (p50 / p95)', f"{bare['model_p50_ms']:.1f} / "
                                            f"{bare['model_p95_ms']:.1f} ms"),
        ('observation (JPEG decode + resize)', f"{bare['obs_ms']:.2f} ms"),
        (f"bare model, batch {args.phones}", f"{bare['batch_ms']:.1f} ms "
                                             f"(vs {args.phones}× batch 1: "
                                             f"{args.phones * bare['model_p50_ms']:.1f} ms)"),
        ('1 phone round trip (p50 / p95)', f'{p50:.1f} / {p95:.1f} ms'),
        ('1 phone server latency (p50)', f'{percentile(srv1, 50):.1f} ms'),
        ('overhead p50 − bare model p50', f"{overhead:.1f} ms "
                                          f"({100 * overhead / bare['model_p50_ms']:.0f}% of "
                                          'model)'),
        ('model in the node, batch 1 (p50)', f'{in_node:.1f} ms'),
        ('system p50 − model in the node p50', f'{system:.1f} ms '
                                               f'({100 * system / in_node:.0f}% of model)'),
        (f'{args.phones} phones round trip (p50 / p95)',
         f'{percentile(rttn, 50):.1f} / {percentile(rttn, 95):.1f} ms'),
        ('throughput 1 phone', f'{thr1:.2f} foresights/s'),
        ('frames without an answer (1 / many phones)', f'{lost1} / {lostn}'),
        (f'throughput {args.phones} phones (batched)',
         f'{thrn:.2f} foresights/s ({thrn / thr1:.2f}× one phone; serial would be 1.00×)'),
    ]
    width = max(len(r[0]) for r in rows)
    print(f"ckpt {ckpt.version} on {args.device}: {ckpt.config.down_dims} U-Net, "
          f"{ckpt.config.observation.image_size} px encoder, {ckpt.config.inference_steps} "
          f'DDIM steps, {args.threads} torch threads, {args.samples} samples per phone')
    for name, value in rows:
        print(f'{name:<{width}}  {value}')
    print(json.dumps({
        'bench': 'foresight_latency', 'device': args.device, 'p50_ms': round(p50, 1),
        'p95_ms': round(p95, 1),
        'model_ms': round(bare['model_p50_ms'], 1),
        'model_p95_ms': round(bare['model_p95_ms'], 1),
        'overhead_ms': round(overhead, 1),
        'overhead_ratio': round(overhead / bare['model_p50_ms'], 3),
        'node_model_ms': round(in_node, 1), 'system_overhead_ms': round(system, 1),
        'system_overhead_ratio': round(system / in_node, 3),
        'server_p50_ms': round(percentile(srv1, 50), 1),
        'phones': args.phones, 'multi_p50_ms': round(percentile(rttn, 50), 1),
        'multi_p95_ms': round(percentile(rttn, 95), 1),
        'batch_model_ms': round(bare['batch_ms'], 1),
        'throughput_1_per_s': round(thr1, 2), 'throughput_multi_per_s': round(thrn, 2),
        'throughput_gain': round(thrn / thr1, 2), 'lost': lost1 + lostn}))


if __name__ == '__main__':
    main()
