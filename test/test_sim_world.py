"""The block-sorting world: layouts, grasping, releasing, stepping, interpolation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robopocket_ros.geometry import rotation_angle
from robopocket_ros.sim import (
    Difficulty,
    SimConfig,
    SimError,
    TaskGeometry,
    World,
    interpolate_scene,
    sample_layout,
    top_down_pose,
)
from robopocket_ros.sim.scoring import first_close_summary, score_episode
from robopocket_ros.wire.topics import GRIPPER_STROKE_M


def test_same_seed_gives_same_layout_and_different_seeds_differ() -> None:
    a, b, c = sample_layout(7), sample_layout(7), sample_layout(8)
    assert np.array_equal(a.blocks, b.blocks) and np.array_equal(a.boxes, b.boxes)
    assert not np.array_equal(a.blocks, c.blocks)


def test_layout_keeps_objects_apart_within_the_spread() -> None:
    cfg = SimConfig(difficulty=Difficulty(spread=0.5))
    geo = cfg.geometry
    for seed in range(30):
        lay = sample_layout(seed, cfg)
        assert np.abs(np.concatenate([lay.blocks, lay.boxes])).max() <= 0.25
        box_gaps = np.abs(lay.boxes[:, None] - lay.boxes[None]).max(-1)[np.triu_indices(3, 1)]
        assert box_gaps.min() >= geo.box_size + 0.02
        assert np.abs(lay.blocks[:, None] - lay.boxes[None]).max(-1).min() >= (
            geo.box_size / 2 + geo.block_size / 2 + 0.02)


def test_impossible_spread_is_rejected_with_advice() -> None:
    with pytest.raises(SimError, match=r'increase Difficulty\.spread'):
        sample_layout(0, SimConfig(difficulty=Difficulty(spread=0.2)))


def _above(world: World, block: int, dx: float = 0.0, dz: float = 0.0) -> np.ndarray:
    x, y, z = world.state.blocks[block]
    return top_down_pose([x + dx, y, z + dz])


def test_closing_at_a_block_grasps_it_and_the_block_follows_the_gripper() -> None:
    world = World.from_seed(1)
    world.teleport(tcp=_above(world, 1, dx=0.015))
    state = world.step(world.state.tcp, 0.0)
    assert state.held == 1 and state.closed
    assert state.width == pytest.approx(0.04)      # the fingers stop at the block
    lifted = world.step(world.state.tcp @ _translation(0, 0, -0.05), 0.0)  # tcp z is down
    assert lifted.blocks[1, 2] == pytest.approx(0.02 + 0.05)
    assert world.record.grasped == [False, True, False]


def _translation(x: float, y: float, z: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def test_closing_beyond_the_grasp_tolerance_grasps_nothing() -> None:
    world = World.from_seed(1, SimConfig(difficulty=Difficulty(grasp_tolerance=0.01)))
    world.teleport(tcp=_above(world, 1, dx=0.015))
    assert world.step(world.state.tcp, 0.0).held == -1
    assert world.record.empty_closes == 1


def test_the_first_close_records_how_far_it_missed_its_nearest_block() -> None:
    world = World.from_seed(1, SimConfig(difficulty=Difficulty(grasp_tolerance=0.01)))
    assert world.record.first_close is None
    world.teleport(tcp=_above(world, 1, dx=0.015, dz=0.005))
    world.step(world.state.tcp, 0.0)
    assert world.record.first_close == pytest.approx((0.015, 0.005))
    world.step(world.state.tcp, GRIPPER_STROKE_M)
    world.teleport(tcp=_above(world, 1))
    world.step(world.state.tcp, 0.0)                     # a later close changes nothing
    assert world.record.first_close == pytest.approx((0.015, 0.005))
    scores = [score_episode(world.record, world.state)]
    assert first_close_summary(scores, 0.02) == pytest.approx(
        {'episodes': 1, 'median_m': 0.015, 'p90_m': 0.015, 'within_tolerance': 1.0})
    assert first_close_summary(scores, 0.01)['within_tolerance'] == 0.0


def test_a_tilted_gripper_does_not_grasp() -> None:
    world = World.from_seed(1)
    tilt = 0.5
    rot = np.eye(4)
    rot[:3, :3] = [[1, 0, 0], [0, math.cos(tilt), -math.sin(tilt)],
                   [0, math.sin(tilt), math.cos(tilt)]]
    world.teleport(tcp=_above(world, 0) @ rot)
    assert world.step(world.state.tcp, 0.0).held == -1


def test_opening_over_a_box_drops_the_block_into_it() -> None:
    world = World.from_seed(2)
    world.teleport(tcp=_above(world, 0))
    world.step(world.state.tcp, 0.0)
    bx, by, _ = world.state.boxes[2]
    world.teleport(tcp=top_down_pose([bx + 0.01, by, 0.07]))
    state = world.step(world.state.tcp, 0.085)
    assert state.held == -1 and state.in_box.tolist() == [2, -1, -1]
    assert state.blocks[0].tolist() == pytest.approx([bx + 0.01, by, 0.02])


def test_a_block_released_on_a_wall_falls_outside_the_box() -> None:
    geo = TaskGeometry()
    world = World.from_seed(2)
    world.teleport(tcp=_above(world, 0))
    world.step(world.state.tcp, 0.0)
    bx, by, _ = world.state.boxes[1]
    world.teleport(tcp=top_down_pose([bx + geo.box_size / 2, by, 0.07]))
    state = world.step(world.state.tcp, 0.085)
    assert state.in_box[0] == -1
    assert state.blocks[0, 0] - bx == pytest.approx(geo.box_size / 2 + geo.block_size / 2 + 0.002)


def test_a_long_move_is_shortened_to_the_step_limit() -> None:
    world = World.from_seed(3)
    start = world.state.tcp[:3, 3].copy()
    state = world.step(top_down_pose(start + np.array([0.5, 0.0, 0.0])), 0.085)
    assert state.tcp[:3, 3] - start == pytest.approx([0.08, 0.0, 0.0])


def test_the_gripper_cannot_go_through_the_table() -> None:
    world = World.from_seed(3)
    pose = world.state.tcp.copy()
    pose[2, 3] = -0.1
    for _ in range(4):
        state = world.step(pose, 0.085)
    assert state.tcp[2, 3] == pytest.approx(0.005)


def test_bad_targets_are_rejected() -> None:
    world = World.from_seed(3)
    with pytest.raises(SimError, match='rigid'):
        world.step(np.full((4, 4), np.nan), 0.085)
    with pytest.raises(SimError, match='finite'):
        world.step(world.state.tcp, float('nan'))
    assert world.state.step == 0


def test_interpolated_scenes_lie_between_steps() -> None:
    world = World.from_seed(4)
    a = world.state
    b = world.step(top_down_pose(a.tcp[:3, 3] + [0.03, 0.0, 0.0], yaw=0.3), 0.0)
    mid = interpolate_scene(a, b, 1 / 3)
    assert mid.tcp[:3, 3] == pytest.approx(a.tcp[:3, 3] + [0.01, 0.0, 0.0])
    assert rotation_angle(a.tcp[:3, :3], mid.tcp[:3, :3]) == pytest.approx(0.1)
    assert rotation_angle(mid.tcp[:3, :3], b.tcp[:3, :3]) == pytest.approx(0.2)
    assert mid.width == pytest.approx(0.085 * 2 / 3)
    assert not mid.closed and interpolate_scene(a, b, 2 / 3).closed
    assert np.allclose(interpolate_scene(a, b, 1.0).tcp, b.tcp)
