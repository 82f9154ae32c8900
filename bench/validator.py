"""Per-frame validator cost: IK + every check, next to one bare pinocchio FK + Jacobian call.

Streams smooth hand-like TCP paths (60 Hz, around the Rizon 4 home pose, with tracking state,
features and gripper width) through DeviceValidator.check and times each call. The baseline
is one ``pinocchio.computeFrameJacobian`` + ``updateFramePlacement`` on the same model: the
least a Jacobian-based IK iteration can cost. Goal: p99 ≤ 1 ms (60 Hz for 8 devices on one
core). Wall time includes preemption by other processes on a shared machine; the thread
CPU time (``time.thread_time``) next to it does not.

    .venv/bin/python bench/validator.py [--paths 16] [--frames 600]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
import pinocchio as pin

from robopocket_ros.kinematics import FeasibilityConfig, RobotModel
from robopocket_ros.util.paths import config_file
from robopocket_ros.validator.device import DeviceValidator

HOME = (0.0, -0.69813, 0.0, 1.570796, 0.0, 0.69813, 0.0)
DT_NS = 16_666_667


def hand_path(model: RobotModel, rng: np.random.Generator, frames: int) -> list[np.ndarray]:
    """A smooth TCP path: two slow sinusoids per axis, up to ±10 cm and ±0.4 rad."""
    home = model.fk(np.array(HOME))
    freq = rng.uniform(0.1, 0.6, (6, 2))
    amp = np.r_[rng.uniform(0.01, 0.05, 3), rng.uniform(0.02, 0.2, 3)]
    phase = rng.uniform(0.0, 2 * math.pi, (6, 2))
    poses = []
    for k in range(frames):
        t = k * DT_NS * 1e-9
        wave = amp * np.sum(np.sin(2 * math.pi * freq * t + phase) - np.sin(phase), axis=1)
        pose = home.copy()
        pose[:3, 3] += wave[:3]
        pose[:3, :3] = pose[:3, :3] @ pin.exp3(wave[3:])
        poses.append(pose)
    return poses


def percentile_us(samples: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(samples) * 1e6, q))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--paths', type=int, default=16)
    parser.add_argument('--frames', type=int, default=600)
    args = parser.parse_args()

    model = RobotModel(config_file('rizon4_robotiq.urdf'))
    rng = np.random.default_rng(0)
    paths = [hand_path(model, rng, args.frames) for _ in range(args.paths)]

    check_s: list[float] = []
    check_cpu_s: list[float] = []
    iterations: list[float] = []
    invalid = 0
    for poses in paths:
        validator = DeviceValidator('bench', model, feasibility=FeasibilityConfig(seed=HOME))
        for k, pose in enumerate(poses):
            t0, c0 = time.perf_counter(), time.thread_time()
            verdict = validator.check(pose, k * DT_NS, 'normal', 300, 0.04)
            check_s.append(time.perf_counter() - t0)
            check_cpu_s.append(time.thread_time() - c0)
            iterations.append(verdict.metrics.get('ik_iterations', 0.0))
            invalid += int(not verdict.valid)

    q = np.array(HOME)
    raw, data = model.model, model.data
    tip = raw.getFrameId('tcp')
    base_s: list[float] = []
    for _ in range(len(check_s)):
        t0 = time.perf_counter()
        pin.computeFrameJacobian(raw, data, q, tip, pin.LOCAL_WORLD_ALIGNED)
        pin.updateFramePlacement(raw, data, tip)
        base_s.append(time.perf_counter() - t0)

    figures = {
        'bench': 'validator',
        'frames': len(check_s),
        'check_p50_us': round(percentile_us(check_s, 50), 1),
        'check_p99_us': round(percentile_us(check_s, 99), 1),
        'check_max_us': round(percentile_us(check_s, 100), 1),
        'check_cpu_p50_us': round(percentile_us(check_cpu_s, 50), 1),
        'check_cpu_p99_us': round(percentile_us(check_cpu_s, 99), 1),
        'fk_jacobian_p50_us': round(percentile_us(base_s, 50), 2),
        'fk_jacobian_p99_us': round(percentile_us(base_s, 99), 2),
        'ik_iterations_mean': round(float(np.mean(iterations)), 2),
        'invalid_frames': invalid,
        'goal_p99_us': 1000.0,
    }
    figures['check_over_fk_p50'] = round(
        figures['check_p50_us'] / figures['fk_jacobian_p50_us'], 1)  # type: ignore[operator]
    print(f'{"what":<34}{"p50 µs":>10}{"p99 µs":>10}')
    print(f'{"DeviceValidator.check (IK+all)":<34}{figures["check_p50_us"]:>10}'
          f'{figures["check_p99_us"]:>10}')
    print(f'{"  same, thread CPU time":<34}{figures["check_cpu_p50_us"]:>10}'
          f'{figures["check_cpu_p99_us"]:>10}')
    print(f'{"bare pinocchio FK + Jacobian":<34}{figures["fk_jacobian_p50_us"]:>10}'
          f'{figures["fk_jacobian_p99_us"]:>10}')
    print(f'frames {len(check_s)}, invalid {invalid}, mean IK iterations '
          f'{figures["ik_iterations_mean"]}, goal p99 ≤ 1000 µs')
    print(json.dumps(figures))


if __name__ == '__main__':
    main()
