"""Per-frame cost of the check between a rig's two arms, next to the single-arm checks.

Two arms of the default robot stand 0.3 m apart and follow smooth hand-like TCP paths
(60 Hz, bench/validator.py's paths around each arm's home; the right arm's moved 0.1 m
towards the left arm's, so that the two grippers, 0.2 m apart on average, now and then come
too close). Each frame runs DeviceValidator.check (IK and every single-arm check) and then
RigCheck.check (the arm's capsule points by FK, and the capsule distances to the other
arm's latest frame); both are timed, with the thread CPU time of the rig check next to its
wall time.

    .venv/bin/python bench/rig_clearance.py [--paths 8] [--frames 600]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from validator import HOME, hand_path, percentile_us

from robopocket_ros.kinematics import FeasibilityConfig, RobotModel
from robopocket_ros.util.paths import config_file
from robopocket_ros.validator.device import DeviceValidator
from robopocket_ros.validator.two_arm import ARMS_TOO_CLOSE, RigCheck, RigCheckConfig

DT_NS = 16_666_667


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--paths', type=int, default=8)
    parser.add_argument('--frames', type=int, default=600)
    args = parser.parse_args()

    model = RobotModel(config_file('rizon4_robotiq.urdf'))
    rng = np.random.default_rng(0)
    bases = {'left': np.eye(4), 'right': np.eye(4)}
    bases['left'][1, 3], bases['right'][1, 3] = 0.15, -0.15
    shift = {'left': np.eye(4), 'right': np.eye(4)}
    shift['right'][1, 3] = 0.1
    single_s: list[float] = []
    rig_s: list[float] = []
    rig_cpu_s: list[float] = []
    flagged = frames = 0
    for _ in range(args.paths):
        pairing = RigCheck(model, RigCheckConfig(assume_shared_world=True))  # one world
        arms = {}
        for arm, base in bases.items():
            pairing.assign(arm, 'bench', arm)  # type: ignore[arg-type]
            arms[arm] = (DeviceValidator(arm, model, feasibility=FeasibilityConfig(seed=HOME),
                                         robot_base=base),
                         [shift[arm] @ base @ pose
                          for pose in hand_path(model, rng, args.frames)])
        for k in range(args.frames):
            for arm, (single, path) in arms.items():
                t0 = time.perf_counter()
                verdict = single.check(path[k], k * DT_NS, 'normal', 300, 0.04)
                t1, c1 = time.perf_counter(), time.thread_time()
                part = pairing.check(arm, verdict, path[k], bases[arm])
                rig_s.append(time.perf_counter() - t1)
                rig_cpu_s.append(time.thread_time() - c1)
                single_s.append(t1 - t0)
                frames += 1
                flagged += int(part is not None and ARMS_TOO_CLOSE in part.reasons)
    print(json.dumps({
        'frames': frames, 'arms_too_close_frames': flagged,
        'single_arm_checks_us': {'p50': round(percentile_us(single_s, 50), 1),
                                 'p99': round(percentile_us(single_s, 99), 1)},
        'rig_check_us': {'p50': round(percentile_us(rig_s, 50), 1),
                         'p99': round(percentile_us(rig_s, 99), 1),
                         'cpu_p50': round(percentile_us(rig_cpu_s, 50), 1)},
    }, indent=1))


if __name__ == '__main__':
    main()
