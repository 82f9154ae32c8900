"""The simulated task suits the default robot: expert demos pass the validator's checks."""

from __future__ import annotations

import itertools

from robopocket_ros.sim import SimConfig, expert_demo, interpolate_scene
from robopocket_ros.validator.defaults import default_robot_model, default_validator


def test_expert_demos_at_30_hz_are_valid_frames_for_the_default_robot() -> None:
    model = default_robot_model()
    cfg = SimConfig()
    for seed in (0, 3):
        validator = default_validator('sim', cfg.robot_base_pose(), model)
        states = expert_demo(seed, cfg).states
        stamp = 0
        reasons: set[str] = set()
        for a, b in itertools.pairwise(states):
            for k in (1, 2, 3):
                scene = interpolate_scene(a, b, k / 3)
                stamp += 33_333_333
                verdict = validator.check(scene.tcp, stamp, 'normal', 400, scene.width)
                reasons.update(verdict.reasons)
        assert reasons == set(), f'seed {seed}'
