"""Policy runner control loop: observation stamp → JointTrajectory published, vs bare model.

Runs ``sim_robot`` (realtime, rendering the 640×480 fisheye wrist camera at 10 Hz) and
``policy_runner`` as separate processes, as on a robot, with a default-sized image policy
(PolicyConfig(): 96 px encoder, U-Net (64, 128, 256), 16 DDIM steps; its last layer zeroed
so that it always asks to stay where it is, which every safety rule accepts: timing does
not depend on the weights). This process holds the enable and reads the runner's
DiagnosticArray: each sent chunk carries ``latency_ms`` (now − the stamp of the image it
was predicted from, on the runner's clock) and ``model_ms`` (the forward pass inside the
runner). The bare model time (DiffusionPolicy.predict on a prepared observation, same
torch threads) is measured in this process after the run.

    ROS_DOMAIN_ID=61 .venv/bin/python bench/policy_runner.py [--samples 30] [--device cuda]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from robot_helpers import constant_checkpoint  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402

from robopocket_ros.msg_adapters.robot import events_from_array  # noqa: E402
from robopocket_ros.nodes.kit.qos import EVENTS  # noqa: E402
from robopocket_ros.policy import Checkpoint, DiffusionPolicy  # noqa: E402
from robopocket_ros.robot.evaluation import ros_environment  # noqa: E402
from robopocket_ros.robot.runner import RunnerEvent  # noqa: E402
from robopocket_ros.sim import SIM_STATE_SPEC, Renderer, SimConfig, World, observe  # noqa: E402
from robopocket_ros.util.launcher import Supervisor, default_spec  # noqa: E402


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile."""
    return float(np.percentile(values, q))


def bare_model(path: Path, device: str, samples: int) -> list[float]:
    """Forward passes (ms) of the policy on an observation of a rendered sim frame."""
    policy = DiffusionPolicy.from_checkpoint(Checkpoint.load(path), device)
    spec = policy.config.observation
    scene = World.from_seed(0).state
    obs = observe(scene, spec, SimConfig().robot_base_pose(), Renderer())
    policy.predict([obs])
    times = []
    for _ in range(samples):
        start = time.perf_counter()
        policy.predict([obs])
        times.append((time.perf_counter() - start) * 1e3)
    return times


def run_nodes(path: Path, device: str, threads: int, samples: int, tmp: Path
              ) -> tuple[list[RunnerEvent], float]:
    """Start both nodes, hold the enable, collect the runner's events until ``samples``
    chunks were sent."""
    sim = default_spec('sim_robot', {'mode': 'realtime'})
    runner = default_spec('policy_runner', {'checkpoint': str(path), 'device': device,
                                            'torch_threads': str(threads)})
    supervisor = Supervisor([sim, runner], ros_environment(), tmp / 'logs')
    context = Context()
    rclpy.init(context=context)
    node = Node('bench_operator', context=context)
    events: list[RunnerEvent] = []
    lock = threading.Lock()

    def on_diag(msg: DiagnosticArray) -> None:
        with lock:
            events.extend(events_from_array(msg))

    node.create_subscription(DiagnosticArray, '/policy_runner/diagnostics', on_diag, EVENTS)
    enable = node.create_publisher(Bool, '/policy_runner/enable', 10)
    node.create_timer(0.05, lambda: enable.publish(Bool(data=True)))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    supervisor.start()
    start = time.monotonic()
    try:
        while True:
            executor.spin_once(timeout_sec=0.05)
            with lock:
                sent = sum(e.kind == 'sent' for e in events)
            if sent >= samples:
                break
            if supervisor.first_exit() is not None or time.monotonic() - start > 60 + 2 * samples:
                raise SystemExit(f'the nodes did not send {samples} chunks; logs in {tmp}')
    finally:
        elapsed = time.monotonic() - start
        supervisor.stop()
        node.destroy_node()
        context.try_shutdown()
    return events, elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--samples', type=int, default=30, help='chunks to measure')
    parser.add_argument('--device', choices=('cpu', 'cuda'), default='cpu')
    parser.add_argument('--threads', type=int, default=1, help='torch threads')
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix='policy-runner-bench-') as name:
        tmp = Path(name)
        path = constant_checkpoint(tmp / 'default.ckpt', step=(0.0, 0.0, 0.0), image_size=96,
                                   full_size=True)
        events, _ = run_nodes(path, args.device, args.threads, args.samples + 2, tmp)
        bare = bare_model(path, args.device, args.samples)
    sent = [e for e in events if e.kind == 'sent'][2:]        # the first two warm up
    other = sorted({f'{e.kind} {e.reason}' for e in events if e.kind != 'sent'})
    latency = [float(e.values['latency_ms']) for e in sent]
    in_runner = [float(e.values['model_ms']) for e in sent]
    p50, p95 = percentile(latency, 50), percentile(latency, 95)
    model50 = percentile(bare, 50)
    runner50 = percentile(in_runner, 50)
    rows = [
        ('control loop: image stamp → trajectory (p50 / p95)', f'{p50:.1f} / {p95:.1f} ms'),
        ('model in the runner (p50 / p95)', f'{percentile(in_runner, 50):.1f} / '
                                            f'{percentile(in_runner, 95):.1f} ms'),
        ('bare model (p50 / p95)', f'{model50:.1f} / {percentile(bare, 95):.1f} ms'),
        ('overhead p50 − bare model p50', f'{p50 - model50:.1f} ms '
                                          f'({100 * (p50 - model50) / model50:.0f}% of model)'),
        ('overhead p50 − model in the runner p50', f'{p50 - runner50:.1f} ms '
                                                   f'({100 * (p50 - runner50) / runner50:.0f}%'
                                                   ' of model)'),
        ('runner events besides sent', ', '.join(other) or 'none'),
    ]
    width = max(len(r[0]) for r in rows)
    print(f'default image policy ({SIM_STATE_SPEC.extras} + 96 px), {args.device}, '
          f'{args.threads} torch threads, {len(sent)} chunks')
    for label, value in rows:
        print(f'{label:<{width}}  {value}')
    print(json.dumps({
        'bench': 'policy_runner', 'device': args.device, 'chunks': len(sent),
        'p50_ms': round(p50, 1), 'p95_ms': round(p95, 1),
        'runner_model_p50_ms': round(percentile(in_runner, 50), 1),
        'model_p50_ms': round(model50, 1), 'model_p95_ms': round(percentile(bare, 95), 1),
        'overhead_ms': round(p50 - model50, 1), 'runner_overhead_ms': round(p50 - runner50, 1),
        'mean_latency_ms': round(statistics.fmean(latency), 1)}))


if __name__ == '__main__':
    main()
