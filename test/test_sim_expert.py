"""The expert solves the task from the start and from messy mid-task states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robopocket_ros.sim import (
    DIFFICULTIES,
    ExpertConfig,
    SimConfig,
    World,
    expert_demo,
    expert_rollout,
    plan,
    score_episode,
    top_down_pose,
)


@pytest.mark.parametrize('difficulty', ['easy', 'normal', 'hard'])
def test_expert_scores_full_marks_from_the_start(difficulty: str) -> None:
    cfg = SimConfig(difficulty=DIFFICULTIES[difficulty])
    for seed in range(20):
        assert expert_demo(seed, cfg).states[-1].solved, f'seed {seed}'


def test_open_loop_expert_plan_scores_nine() -> None:
    for seed in range(20):
        world = World.from_seed(seed)
        p = plan(world.state)
        for pose, width in zip(p.poses, p.widths, strict=True):
            world.step(pose, float(width))
        assert score_episode(world.record, world.state).points == 9, f'seed {seed}'


def test_expert_plan_respects_its_speed() -> None:
    cfg = ExpertConfig()
    world = World.from_seed(3)
    p = plan(world.state, config=cfg)
    path = np.concatenate([world.state.tcp[None, :3, 3], p.poses[:, :3, 3]])
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).max() <= cfg.speed * 0.1 + 1e-9


def _mess_up(world: World, rng: np.random.Generator) -> None:
    """Put blocks in random boxes or table spots, maybe hold one, tilt and close."""
    for block in rng.permutation(3):
        choice = rng.integers(3)
        if choice == 0:
            continue
        x, y, z = world.state.blocks[block]
        world.teleport(tcp=top_down_pose([x, y, z]))
        world.step(world.state.tcp, 0.0)
        if choice == 1:
            bx, by, _ = world.state.boxes[rng.integers(3)]
            world.teleport(tcp=top_down_pose([bx, by, 0.07]))
        else:
            world.teleport(tcp=top_down_pose([*rng.uniform(-0.3, 0.3, 2), 0.03]))
        world.step(world.state.tcp, 0.085)
    if rng.random() < 0.5:
        block = int(rng.integers(3))
        x, y, z = world.state.blocks[block]
        world.teleport(tcp=top_down_pose([x + 0.01, y, z]))
        world.step(world.state.tcp, 0.0)
    tilt = rng.uniform(0.0, 0.5)
    tilted = np.eye(4)
    tilted[:3, :3] = [[1, 0, 0], [0, math.cos(tilt), -math.sin(tilt)],
                      [0, math.sin(tilt), math.cos(tilt)]]
    pose = top_down_pose([*rng.uniform(-0.3, 0.3, 2), rng.uniform(0.02, 0.3)],
                         yaw=rng.uniform(-1, 1)) @ tilted
    world.teleport(tcp=pose)
    if world.state.held < 0 and rng.random() < 0.5:
        world.step(world.state.tcp, 0.0)        # closed on nothing


def test_expert_solves_perturbed_mid_task_states() -> None:
    rng = np.random.default_rng(42)
    seen = {'wrong_box': 0, 'held': 0, 'closed_empty': 0, 'own_box': 0}
    for seed in range(40):
        world = World.from_seed(seed)
        _mess_up(world, rng)
        s = world.state
        seen['wrong_box'] += int(((s.in_box >= 0) & ~s.in_own_box).any())
        seen['held'] += int(s.held >= 0)
        seen['closed_empty'] += int(s.closed and s.held < 0)
        seen['own_box'] += int(s.in_own_box.any())
        start = world.state.step
        result = expert_rollout(world, max_steps=start + 400)
        assert result.states[-1].solved, f'seed {seed}'
    assert min(seen.values()) >= 5, seen


def test_expert_sets_down_a_block_held_out_of_order() -> None:
    world = World.from_seed(6)
    x, y, z = world.state.blocks[2]
    world.teleport(tcp=top_down_pose([x, y, z]))
    world.step(world.state.tcp, 0.0)
    expert_rollout(world)
    score = score_episode(world.record, world.state)
    assert world.state.solved and score.sorted_order == (0, 1, 2) and score.points == 9


def test_expert_plans_nothing_when_solved() -> None:
    world = World.from_seed(7)
    expert_rollout(world)
    p = plan(world.state)
    assert len(p) == 0
    poses, widths = p.window(world.state.tcp, world.state.width, 16)
    assert np.allclose(poses, world.state.tcp) and np.allclose(widths, world.state.width)


def test_open_loop_plan_sets_a_wrong_block_down_and_still_solves() -> None:
    world = World.from_seed(8)
    x, y, z = world.state.blocks[1]
    world.teleport(tcp=top_down_pose([x, y, z]))
    world.step(world.state.tcp, 0.0)                # holding green while red is next
    p = plan(world.state)
    for pose, width in zip(p.poses, p.widths, strict=True):
        world.step(pose, float(width))
    assert world.state.solved
    assert score_episode(world.record, world.state).sorted_order == (0, 1, 2)


def test_a_block_is_put_beside_a_wrong_block_lying_in_its_box() -> None:
    world = World.from_seed(9)
    x, y, z = world.state.blocks[2]
    world.teleport(tcp=top_down_pose([x, y, z]))
    world.step(world.state.tcp, 0.0)
    bx, by, _ = world.state.boxes[0]
    world.teleport(tcp=top_down_pose([bx, by, 0.07]))
    world.step(world.state.tcp, 0.085)              # blue dropped in the middle of red's box
    expert_rollout(world)
    assert world.state.solved
    assert np.linalg.norm(world.state.blocks[0, :2] - [bx, by]) > 0.03
