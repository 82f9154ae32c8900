"""Foresight round trip: phone client → bridge → inference → bridge → phone, vs bare model.

Runs the real phone bridge and inference node as separate processes (as `robopocket up`
does) with the default policy (PolicyConfig(): 96 px ResNet-18-style GroupNorm encoder,
U-Net (64, 128, 256), 16 DDIM steps; random weights: timing does not depend on them), and
reference phone clients over a real WebSocket. Each phone runs closed loop: send a frame
(640×480 JPEG), wait for its foresight, repeat. The inference node uses the pose rule with
a 1 m reach, so every frame that arrives while no query is out fires one: each foresight
answers the frame just sent. The bare model time (the node's own computation on a prepared
observation: ``sample`` of as many plans per query as the node draws) is measured in this
process first, at 1 thread and at one per core; the faster is the limit the round trip is
compared with. ``--plans 1 2 4`` measures each plan count (the node's ``samples``) in turn,
side by side; ``--runs`` repeats everything and prints every run.

    .venv/bin/python bench/foresight_latency.py [--samples 40] [--phones 4] [--runs 5]
        [--plans 1 2] [--device cuda]

``--load demo`` measures foresight under the demo's full load instead, ``--runs`` times.
Each run: the bare model (the demo's policy, ``--plan`` sizes, ``--obs``; random weights),
then the phone bridge and the inference node alone (isolated), then all five nodes of the
demo (its DemoSystem: trainer finetuning on recorded demos and corrections, validator,
dataset writer) with the demo's simulated phones running instant PI in another process.
A measuring sim phone streams still frames at 30 Hz throughout; its round trip is the
frame's send → its foresight's arrival, under the demo's query rules (a query per
execution horizon). Under load the trainer's ``online.yield_to_inference`` is switched
live (``--yielding both``: on and off in turns; ``all``: then a last phase with the
trainer stopped, ``online.max_steps`` 1) and its steps/s measured from /trainer/status.
The load mode runs every model on the demo's device choice (``auto``), not ``--device``.

    .venv/bin/python bench/foresight_latency.py --load demo --runs 3 [--plan quick]
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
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
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from robopocket_ros.demo.plan import DemoPlan  # noqa: E402
from robopocket_ros.demo.system import SystemSettings  # noqa: E402
from robopocket_ros.domain.camera import CameraModel  # noqa: E402
from robopocket_ros.domain.observation import (  # noqa: E402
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


def default_checkpoint(path: Path, device: str, backend: str
                       ) -> tuple[Checkpoint, DiffusionPolicy]:
    cfg = PolicyConfig()
    torch.manual_seed(0)
    model = DiffusionModel(cfg)
    low, high = np.full(10, -0.1), np.full(10, 0.1)
    low[3:9], high[3:9] = -1.0, 1.0
    low[9], high[9] = 0.0, GRIPPER_STROKE_M
    norm = Normalizer.fit(low, high, np.zeros(cfg.low_dim_size), np.ones(cfg.low_dim_size))
    ckpt = Checkpoint(cfg, norm, model.state_dict(), 'bench-default')
    ckpt.save(path, include_training=False)
    return ckpt, DiffusionPolicy(model, norm, ckpt.version, device, backend)


def bare_model(policy: DiffusionPolicy, jpeg: bytes, samples: int, phones: int,
               plans: int = 1) -> dict[str, float]:
    """The model alone on one observation (``plans`` plans drawn in one pass, as the node
    does) and on ``phones`` observations."""
    frame = TimedFrame(stamp_ns=0, tcp_pose=np.eye(4), gripper_width=0.04, jpeg=jpeg)
    obs_times, one, many = [], [], []
    obs: Observation = build_observation(policy.config.observation, frame)
    seeds = [list(range(plans))]
    for i in range(samples + 3):
        t0 = time.perf_counter()
        obs = build_observation(policy.config.observation, frame)
        t1 = time.perf_counter()
        policy.sample([obs], seeds)
        t2 = time.perf_counter()
        if i >= 3:
            obs_times.append((t1 - t0) * 1e3)
            one.append((t2 - t1) * 1e3)
    for i in range(max(5, samples // 2) + 2):
        t0 = time.perf_counter()
        policy.sample([obs] * phones, seeds * phones)
        if i >= 2:
            many.append((time.perf_counter() - t0) * 1e3)
    return {'obs_ms': statistics.median(obs_times), 'model_p50_ms': percentile(one, 50),
            'model_p95_ms': percentile(one, 95), 'batch_ms': statistics.median(many)}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return int(sock.getsockname()[1])


class MetaListener:
    """Collects every device's foresight/meta over DDS (the node's own model time) and the
    trainer's status; sets trainer parameters."""

    def __init__(self, domain_id: int, devices: list[str]) -> None:
        import threading

        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from std_msgs.msg import String

        from robopocket_ros.nodes.kit.qos import EVENTS

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node('foresight_bench', context=self.context)
        from robopocket_ros.wire import topics

        self.metas: list[dict[str, object]] = []
        self.timed: list[tuple[float, str, dict[str, Any]]] = []
        """(arrival, device, meta) of every foresight."""
        self.trainer: list[tuple[float, dict[str, Any]]] = []
        for device in devices:
            self.node.create_subscription(
                String, f'/{device}/foresight/meta',
                lambda m, d=device: self._meta(d, json.loads(m.data)), EVENTS)
        self.node.create_subscription(
            String, topics.TRAINER_STATUS,
            lambda m: self.trainer.append((time.monotonic(), json.loads(m.data))), EVENTS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _meta(self, device: str, meta: dict[str, Any]) -> None:
        self.metas.append(meta)
        self.timed.append((time.monotonic(), device, meta))

    def forget(self) -> None:
        """Drop every foresight and trainer status heard so far."""
        self.timed.clear()
        self.trainer.clear()

    def devices_served(self) -> set[str]:
        """Devices that got a foresight."""
        return {device for _, device, _ in self.timed}

    def node_model_ms(self, device: str, since: float) -> list[float]:
        """The node's model time of ``device``'s foresights since ``since``."""
        return [float(m['extra']['model_ms']) for t, d, m in self.timed
                if d == device and t >= since]

    def trainer_at(self, when: float) -> tuple[float, dict[str, Any]] | None:
        """The last trainer status heard by ``when``."""
        heard = [entry for entry in self.trainer if entry[0] <= when]
        return heard[-1] if heard else None

    def set_trainer(self, name: str, value: object, timeout: float = 30.0) -> None:
        """Set one trainer parameter (it must be live)."""
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(self.node, 'trainer')
        if not client.wait_for_services(timeout):
            raise RuntimeError('the trainer\'s parameter services did not appear')
        future = client.set_parameters([Parameter(name, value=value)])
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise RuntimeError(f'setting {name} timed out')
            time.sleep(0.05)
        result = future.result()
        if result is None or not result.results[0].successful:
            raise RuntimeError(f'the trainer refused {name}={value!r}: {result}')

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
                device: str, backend: str, plans: int = 1) -> list[subprocess.Popen[bytes]]:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('ROS_LOG_DIR', str(log_dir))
    cmds = {
        'phone_bridge': ['-p', 'bridge.host:=127.0.0.1', '-p', f'bridge.port:={port}', '-p',
                         f'bridge.token:={TOKEN}'],
        'inference': ['-p', f'checkpoint:={ckpt}', '-p', f'device:={device}', '-p',
                      'rules.policy:=pose', '-p', 'rules.reach_distance_m:=1.0', '-p',
                      f'torch_threads:={threads}', '-p', 'discovery_period_s:=0.1',
                      '-p', f'backend:={backend}', '-p', f'samples:={plans}'],
    }
    procs = []
    for name, params in cmds.items():
        out = open(log_dir / f'{name}.log', 'wb')
        procs.append(subprocess.Popen(
            [sys.executable, '-m', f'robopocket_ros.nodes.{name}', '--ros-args', *params],
            cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True))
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


# -- --load demo ------------------------------------------------------------------------------

PROBE = 'bench_probe'
LABELS = {'on': 'yield on', 'off': 'yield off', 'idle': 'trainer stopped'}
LOAD_DEMOS = 6
LOAD_CORRECTIONS = 2


def demo_data(plan: DemoPlan, root: Path) -> None:
    """Expert demos and corrections recorded into ``root`` (so the trainer trains at once)."""
    from robopocket_ros.dataset import DataRoot
    from robopocket_ros.sim import SimConfig, expert_demo
    from robopocket_ros.sim.recording import record_segments
    from robopocket_ros.sim.render import Renderer

    config = SimConfig()
    seeds = plan.base_seeds()[:LOAD_DEMOS + LOAD_CORRECTIONS]
    segments = [expert_demo(seed, config) for seed in seeds]
    segments[LOAD_DEMOS:] = [dataclasses.replace(seg, kind='correction')
                             for seg in segments[LOAD_DEMOS:]]
    data = DataRoot(root)
    data.acquire()
    try:
        record_segments(data, segments, device='sim_synth', user='sim_expert',
                        task='block_sorting', robot_base=config.robot_base_pose(),
                        start_ns=time.time_ns(), prefix='bench',
                        renderer=Renderer(geometry=config.geometry)
                        if plan.obs == 'image' else None)
    finally:
        data.release()


def demo_checkpoint(plan: DemoPlan, root: Path, path: Path) -> Checkpoint:
    """The demo's policy with random weights and the recorded data's normaliser."""
    from robopocket_ros.dataset import DataRoot
    from robopocket_ros.dataset.reading.samples import SampleDataset

    cfg = plan.policy_config()
    stats = SampleDataset(DataRoot(root).episodes(), cfg.observation, cfg.pred_horizon,
                          cfg.action_dt).stats()
    torch.manual_seed(0)
    ckpt = Checkpoint(cfg, Normalizer.from_stats(stats), DiffusionModel(cfg).state_dict(),
                      'bench-demo')
    ckpt.save(path, include_training=False)
    return ckpt


def load_phones(settings: SystemSettings, plan: DemoPlan) -> None:
    """The demo's phones doing instant PI until terminated (a child process)."""
    from robopocket_ros.demo import phases

    torch.set_num_threads(1)
    endless = dataclasses.replace(plan, streamed_demos=0, budget=10**9, pi_timeout_s=1e9)
    asyncio.run(phases.phone_round(settings, endless, lambda: None))


class Probe:
    """The measuring phone: streams still frames, times each foresight from its frame."""

    def __init__(self, settings: SystemSettings, plan: DemoPlan) -> None:
        from robopocket_ros.sim.phone import SimPhone, SimPhoneConfig

        self.phone = SimPhone(settings.url, settings.token, SimPhoneConfig(
            device=PROBE, image_every=3 if plan.obs == 'image' else 0, timeout_s=30.0))
        self.rtts: list[float] = []
        self.phone.client.on('foresight', self._on_foresight)

    def _on_foresight(self, foresight: Any) -> None:
        sent = self.phone.sent_ns(foresight.frame_seq)
        if sent is not None:
            self.rtts.append((self.phone.client.now_ns() - sent) / 1e6)

    async def stream(self) -> None:
        """Connect, then stream until cancelled."""
        await self.phone.connect_within(120.0)
        try:
            while True:
                await self.phone.hold(1)
        finally:
            await self.phone.close()

    async def measure(self, samples: int, warmup: int = 3) -> tuple[list[float], float]:
        """``samples`` round trips (after ``warmup``) and when the first counted one began."""
        self.rtts = []
        deadline = time.monotonic() + 60.0 + 5.0 * (samples + warmup)
        while len(self.rtts) < warmup:
            await asyncio.sleep(0.05)
            if time.monotonic() > deadline:
                raise RuntimeError('the measuring phone got no foresight')
        start = time.monotonic()
        while len(self.rtts) < warmup + samples:
            await asyncio.sleep(0.05)
            if time.monotonic() > deadline:
                raise RuntimeError(f'only {len(self.rtts)} foresights in time')
        return self.rtts[warmup:warmup + samples], start


def summary(rtts: list[float], node_ms: list[float]) -> dict[str, float]:
    return {'p50_ms': round(percentile(rtts, 50), 1), 'p95_ms': round(percentile(rtts, 95), 1),
            'count': len(rtts), 'node_model_p50_ms': round(percentile(node_ms, 50), 1),
            'node_model_p95_ms': round(percentile(node_ms, 95), 1)}


async def measure_isolated(settings: SystemSettings, plan: DemoPlan, listener: MetaListener,
                           samples: int) -> dict[str, float]:
    probe = Probe(settings, plan)
    streaming = asyncio.ensure_future(probe.stream())
    try:
        rtts, since = await probe.measure(samples)
    finally:
        streaming.cancel()
        await asyncio.gather(streaming, return_exceptions=True)
    return summary(rtts, listener.node_model_ms(PROBE, since))


async def measure_loaded(settings: SystemSettings, plan: DemoPlan, listener: MetaListener,
                         samples: int, modes: list[str]) -> dict[str, dict[str, float]]:
    probe = Probe(settings, plan)
    streaming = asyncio.ensure_future(probe.stream())
    load = {f'sim_pocket_{i + 1}' for i in range(plan.phones)}
    out: dict[str, dict[str, float]] = {}
    try:
        deadline = time.monotonic() + 300.0
        while not (load <= listener.devices_served() and listener.trainer
                   and listener.trainer[-1][1]['state'] in ('training', 'yielding')):
            if time.monotonic() > deadline:
                raise RuntimeError('the load did not start (phones in PI, trainer training)')
            await asyncio.sleep(0.5)
        for mode in modes:
            if mode == 'idle':            # the trainer finishes: no training at all
                await asyncio.to_thread(listener.set_trainer, 'online.max_steps', 1)
            else:
                await asyncio.to_thread(listener.set_trainer, 'online.yield_to_inference',
                                        mode == 'on')
            await asyncio.sleep(2.0)
            rtts, since = await probe.measure(samples)
            end = time.monotonic()
            first, last = listener.trainer_at(since), listener.trainer_at(end)
            assert first is not None and last is not None
            steps = last[1]['step'] - first[1]['step']
            span = max(last[0] - first[0], 1e-9)
            out[mode] = {
                **summary(rtts, listener.node_model_ms(PROBE, since)),
                'train_steps_per_s': round(steps / span, 2),
                'yielded_share': round((last[1].get('yielded_s', 0.0)
                                        - first[1].get('yielded_s', 0.0)) / span, 3),
                'load_foresights_per_s': round(sum(
                    1 for t, d, _ in listener.timed if d in load and since <= t <= end)
                    / max(end - since, 1e-9), 2)}
    finally:
        streaming.cancel()
        await asyncio.gather(streaming, return_exceptions=True)
    return out


def load_run(plan: DemoPlan, tmp: Path, listener: MetaListener, samples: int,
             modes: list[str], model_process: bool = True) -> dict[str, Any]:
    """One run: bare model, isolated round trip, loaded round trips (each yielding mode);
    ``model_process``: the inference node's parameter, in both."""
    import multiprocessing

    from robopocket_ros.demo.system import DemoSystem, node_env
    from robopocket_ros.inference.timing import predict_times_ms, probe_observation
    from robopocket_ros.util.launcher import Supervisor, default_spec

    data_root = tmp / 'data'
    demo_data(plan, data_root)
    ckpt = demo_checkpoint(plan, data_root, tmp / 'base.ckpt')
    policy = DiffusionPolicy.from_checkpoint(ckpt, 'auto')
    bare = predict_times_ms(policy, [probe_observation(ckpt.config)], 2 * samples)
    del policy
    online = plan.online_config()

    def settings(name: str) -> SystemSettings:
        return SystemSettings.create(
            data_root, tmp / 'base.ckpt', tmp / name, max_steps=0, sync_every=plan.sync_every,
            batch_size=online.batch_size, lr=online.lr, encoder_lr=online.encoder_lr,
            online_fraction=online.online_fraction, seed=plan.seed)

    env = node_env()
    alone = settings('isolated_logs')
    ov = alone.overrides()
    inference = {'model_process': str(model_process).lower()}
    supervisor = Supervisor([default_spec('phone_bridge', ov['phone_bridge']), default_spec(
        'inference', {**ov['inference'], **inference, 'checkpoint': str(tmp / 'base.ckpt')})],
        env=env, log_dir=alone.log_dir)
    supervisor.start()
    try:
        isolated = asyncio.run(measure_isolated(alone, plan, listener, samples))
    finally:
        supervisor.stop()
    loaded_settings = settings('loaded_logs')
    listener.forget()                 # the last run's trainer and phones must not count
    system = DemoSystem(loaded_settings, env, {'inference': inference})
    system.start()
    phones = multiprocessing.get_context('spawn').Process(
        target=load_phones, args=(loaded_settings, plan), daemon=True)
    phones.start()
    try:
        loaded = asyncio.run(measure_loaded(loaded_settings, plan, listener, samples, modes))
    finally:
        phones.terminate()
        phones.join(10)
        system.stop()
    run: dict[str, Any] = {'model_process': model_process,
                           'bare_p50_ms': round(percentile(bare, 50), 1),
                           'bare_p95_ms': round(percentile(bare, 95), 1),
                           'isolated': isolated, 'loaded': loaded}
    run['isolated_over_bare_p95'] = round(isolated['p95_ms'] / run['bare_p95_ms'], 2)
    for mode, figures in loaded.items():
        run[f'loaded_{mode}_over_isolated_p95'] = round(
            figures['p95_ms'] / isolated['p95_ms'], 2)
    return run


def load_main(args: argparse.Namespace) -> None:
    plan = (DemoPlan.quick if args.plan == 'quick' else DemoPlan.default)(obs=args.obs)
    modes = {'on': ['on'], 'off': ['off'], 'both': ['on', 'off'],
             'all': ['on', 'off', 'idle']}[args.yielding]
    pair = [m for m in modes if m != 'idle']
    torch.set_num_threads(args.threads)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randrange(1, 230)))
    listener = MetaListener(int(os.environ['ROS_DOMAIN_ID']), [PROBE] + [
        f'sim_pocket_{i + 1}' for i in range(plan.phones)])
    cfg = plan.policy_config()
    print(f'--load demo: {args.plan} plan, {plan.phones} PI phones, {args.obs} policy '
          f'(U-Net {cfg.down_dims}, {cfg.inference_steps} DDIM steps, random weights), '
          f'{args.samples} round trips per phase; round trip = frame sent -> its foresight '
          'in (wall ms), steps/s from /trainer/status')
    runs = []
    try:
        hosts = {'on': [True], 'off': [False], 'both': [True, False]}[args.model_process]
        for index in range(args.runs):
            for host in (hosts if index % 2 == 0 else hosts[::-1]):
                order = (pair if index % 2 == 0 else pair[::-1]) + modes[len(pair):]
                with tempfile.TemporaryDirectory(prefix='foresight-load-') as tmp:
                    run = load_run(plan, Path(tmp), listener, args.samples, order, host)
                runs.append(run)
                iso = run['isolated']
                line = (f"run {index + 1}, model process {'on' if host else 'off'}: bare p95 "
                        f"{run['bare_p95_ms']:.1f} ms, isolated p50/p95 "
                        f"{iso['p50_ms']:.1f}/{iso['p95_ms']:.1f} ms (isolated/bare p95 "
                        f"{run['isolated_over_bare_p95']:.2f})")
                for mode, fig in run['loaded'].items():
                    line += (f"; {LABELS[mode]}: loaded p50/p95 {fig['p50_ms']:.1f}/"
                             f"{fig['p95_ms']:.1f} ms (loaded/isolated p95 "
                             f"{run[f'loaded_{mode}_over_isolated_p95']:.2f}), train "
                             f"{fig['train_steps_per_s']:.2f} steps/s, yielded "
                             f"{100 * fig['yielded_share']:.0f}% of the time, load "
                             f"{fig['load_foresights_per_s']:.1f} foresights/s")
                print(line, flush=True)
    finally:
        listener.close()
    print(json.dumps({'bench': 'foresight_latency', 'load': 'demo', 'plan': args.plan,
                      'obs': args.obs, 'phones': plan.phones, 'samples': args.samples,
                      'yielding': args.yielding, 'runs': runs}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--samples', type=int, default=40, help='round trips per phone')
    parser.add_argument('--phones', type=int, default=4, help='phones in the batched run')
    parser.add_argument('--device', choices=('cpu', 'cuda'), default='cpu')
    parser.add_argument('--threads', type=int, default=1,
                        help='torch threads, for the bare model and the node')
    parser.add_argument('--backend', choices=('auto', 'eager', 'openvino'), default='auto',
                        help='model backend of the node and of the bare model (docs/policy.md)')
    parser.add_argument('--load', choices=('none', 'demo'), default='none',
                        help="demo: measure under the demo's full load (module docstring)")
    parser.add_argument('--runs', type=int, default=1, help='repetitions (every run printed)')
    parser.add_argument('--plans', type=int, nargs='+', default=[1],
                        help="isolated: the node's samples (plans per query), each measured "
                        'against the bare model drawing as many; 1 2 4 shows their cost')
    parser.add_argument('--model-process', choices=('on', 'off', 'both'), default='on',
                        help="--load demo: the inference node's model_process (both: each "
                        'run measures both, in alternating order)')
    parser.add_argument('--plan', choices=('default', 'quick'), default='default',
                        help="--load demo: the demo preset whose sizes and phones to use")
    parser.add_argument('--obs', choices=('state', 'image'), default='state',
                        help="--load demo: the demo's policy observation")
    parser.add_argument('--yielding', choices=('on', 'off', 'both', 'all'), default='both',
                        help="--load demo: the trainer's online.yield_to_inference; all: "
                        'also a last phase with the trainer stopped (online.max_steps)')
    args = parser.parse_args()
    if args.load == 'demo':
        load_main(args)
        return
    isolated_main(args)

def isolated_run(args: argparse.Namespace, plans: int, jpeg: bytes) -> dict[str, Any]:
    """One isolated run at ``plans`` plans per query: the bare model (the node's own
    computation: ``sample`` of ``plans`` plans, at 1 thread, at one per core and at
    ``--threads``; the fastest is the limit),
    then the bridge and the inference node with 1 and with ``--phones`` phones."""
    with tempfile.TemporaryDirectory(prefix='foresight-bench-') as tmp:
        tmp_path = Path(tmp)
        ckpt_path = tmp_path / 'default.ckpt'
        ckpt, policy = default_checkpoint(ckpt_path, args.device, args.backend)
        bare = {}
        for threads in sorted({1, os.cpu_count() or 1, args.threads}):
            torch.set_num_threads(threads)
            bare[threads] = bare_model(policy, jpeg, args.samples, args.phones, plans)
        torch.set_num_threads(args.threads)
        del policy
        port = free_port()
        domain_id = random.SystemRandom().randrange(1, 230)
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        listener = MetaListener(domain_id, ['bench_1_0'] + [
            f'bench_{args.phones}_{i}' for i in range(args.phones)])
        procs = start_nodes(ckpt_path, port, args.threads, tmp_path, domain_id, args.device,
                            args.backend, plans)
        try:
            one = asyncio.run(run_phones(port, jpeg, 1, args.samples))
            node_one = listener.model_ms(batch=1)
            many = asyncio.run(run_phones(port, jpeg, args.phones, args.samples))
        finally:
            stop_nodes(procs)
            listener.close()
    rtt1, srv1, el1, n1, lost1 = one
    rttn, _, eln, nn, lostn = many
    fastest = min(bare, key=lambda t: bare[t]['model_p95_ms'])
    limit = bare[fastest]
    return {'plans': plans, 'bare': bare, 'fastest_threads': fastest,
            'bare_p50_ms': limit['model_p50_ms'], 'bare_p95_ms': limit['model_p95_ms'],
            'obs_ms': limit['obs_ms'], 'batch_ms': bare[args.threads]['batch_ms'],
            'p50_ms': percentile(rtt1, 50), 'p95_ms': percentile(rtt1, 95),
            'server_p50_ms': percentile(srv1, 50), 'node_model_ms': percentile(node_one, 50),
            'multi_p50_ms': percentile(rttn, 50), 'multi_p95_ms': percentile(rttn, 95),
            'throughput_1_per_s': n1 / el1, 'throughput_multi_per_s': nn / eln,
            'lost': lost1 + lostn, 'version': ckpt.version, 'config': ckpt.config}


def isolated_main(args: argparse.Namespace) -> None:
    """``--runs`` isolated runs at each ``--plans`` count; every run printed."""
    jpeg = scene_jpeg()
    results = []
    for run in range(1, args.runs + 1):
        for plans in args.plans:
            r = isolated_run(args, plans, jpeg)
            results.append(r)
            _print_isolated(args, run, r)
    print(f"\n{'run':>4}{'plans':>6}{'bare p95':>10}{'round trip p50/p95':>20}"
          f"{'p95 / bare p95':>16}{'model in node':>15}{args.phones:>3} phones /s")
    for i, r in enumerate(results):
        print(f"{i // len(args.plans) + 1:>4}{r['plans']:>6}{r['bare_p95_ms']:>10.1f}"
              f"{r['p50_ms']:>11.1f} / {r['p95_ms']:<6.1f}"
              f"{r['p95_ms'] / r['bare_p95_ms']:>16.2f}{r['node_model_ms']:>15.1f}"
              f"{r['throughput_multi_per_s'] / r['throughput_1_per_s']:>11.2f}x")
    if len(args.plans) > 1:
        one = {i // len(args.plans): r for i, r in enumerate(results) if r['plans'] == 1}
        for i, r in enumerate(results):
            base = one.get(i // len(args.plans))
            if base is not None and r['plans'] != 1:
                print(f"run {i // len(args.plans) + 1}: {r['plans']} plans cost "
                      f"{r['bare_p50_ms'] / base['bare_p50_ms']:.2f}x one plan (bare p50), "
                      f"{r['p50_ms'] / base['p50_ms']:.2f}x (round trip p50)")


def _print_isolated(args: argparse.Namespace, run: int, r: dict[str, Any]) -> None:
    cfg = r['config']
    p50, bare50 = r['p50_ms'], r['bare_p50_ms']
    overhead = p50 - bare50
    in_node = r['node_model_ms']
    system = p50 - in_node
    thr1, thrn = r['throughput_1_per_s'], r['throughput_multi_per_s']
    rows = [
        ('bare model, batch 1 (p50 / p95)', '; '.join(
            f"{t} thr {b['model_p50_ms']:.1f} / {b['model_p95_ms']:.1f} ms"
            for t, b in r['bare'].items())),
        ('observation (JPEG decode + resize)', f"{r['obs_ms']:.2f} ms"),
        (f"bare model, batch {args.phones}", f"{r['batch_ms']:.1f} ms "
                                             f"(vs {args.phones}x batch 1: "
                                             f"{args.phones * bare50:.1f} ms)"),
        ('1 phone round trip (p50 / p95)', f"{p50:.1f} / {r['p95_ms']:.1f} ms"),
        ('  p95 / fastest bare p95 (goal <= 1.10)',
         f"{r['p95_ms'] / r['bare_p95_ms']:.2f} (bare at {r['fastest_threads']} thr)"),
        ('1 phone server latency (p50)', f"{r['server_p50_ms']:.1f} ms"),
        ('overhead p50 - bare model p50', f"{overhead:.1f} ms "
                                          f"({100 * overhead / bare50:.0f}% of model)"),
        ('model in the node, batch 1 (p50)', f'{in_node:.1f} ms'),
        ('system p50 - model in the node p50', f'{system:.1f} ms '
                                               f'({100 * system / in_node:.0f}% of model)'),
        (f'{args.phones} phones round trip (p50 / p95)',
         f"{r['multi_p50_ms']:.1f} / {r['multi_p95_ms']:.1f} ms"),
        ('throughput 1 phone', f'{thr1:.2f} foresights/s'),
        ('frames without an answer', f"{r['lost']}"),
        (f'throughput {args.phones} phones (batched)',
         f'{thrn:.2f} foresights/s ({thrn / thr1:.2f}x one phone; serial would be 1.00x)'),
    ]
    width = max(len(row[0]) for row in rows)
    print(f"run {run}: ckpt {r['version']} on {args.device}: {cfg.down_dims} U-Net, "
          f"{cfg.observation.image_size} px encoder, {cfg.inference_steps} DDIM steps, "
          f"{r['plans']} plans per query, {args.threads} torch threads in the node, backend "
          f'{args.backend}, {args.samples} samples per phone')
    for name, value in rows:
        print(f'{name:<{width}}  {value}')
    print(json.dumps({
        'bench': 'foresight_latency', 'run': run, 'device': args.device,
        'backend': args.backend, 'plans': r['plans'],
        'p50_ms': round(p50, 1), 'p95_ms': round(r['p95_ms'], 1),
        'model_ms': round(bare50, 1), 'model_p95_ms': round(r['bare_p95_ms'], 1),
        'bare_threads': r['fastest_threads'],
        'p95_over_bare_p95': round(r['p95_ms'] / r['bare_p95_ms'], 3),
        'overhead_ms': round(overhead, 1), 'overhead_ratio': round(overhead / bare50, 3),
        'node_model_ms': round(in_node, 1), 'system_overhead_ms': round(system, 1),
        'system_overhead_ratio': round(system / in_node, 3),
        'server_p50_ms': round(r['server_p50_ms'], 1),
        'phones': args.phones, 'multi_p50_ms': round(r['multi_p50_ms'], 1),
        'multi_p95_ms': round(r['multi_p95_ms'], 1),
        'batch_model_ms': round(r['batch_ms'], 1),
        'throughput_1_per_s': round(thr1, 2), 'throughput_multi_per_s': round(thrn, 2),
        'throughput_gain': round(thrn / thr1, 2), 'lost': r['lost']}))


if __name__ == '__main__':
    main()
