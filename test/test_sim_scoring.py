"""The paper's block-sorting score, including the LIS rule for a wrong order."""

from __future__ import annotations

import pytest

from robopocket_ros.sim import (
    SimError,
    World,
    longest_increasing_subsequence,
    score_episode,
    score_points,
    top_down_pose,
)

R, G, B = 0, 1, 2


def test_sorting_in_order_scores_nine() -> None:
    assert score_points([0, 0, 0], [R, G, B]) == 9


def test_sorting_r_b_g_scores_six() -> None:
    assert score_points([0, 0, 0], [R, B, G]) == 6


def test_sorting_b_g_r_scores_three() -> None:
    assert score_points([0, 0, 0], [B, G, R]) == 3


def test_unsorted_blocks_keep_their_partial_points() -> None:
    # R sorted; G grasped but left elsewhere (2); B only approached (1).
    assert score_points([2, 2, 1], [R]) == 6


def test_longest_increasing_subsequence_is_strict() -> None:
    assert longest_increasing_subsequence([]) == 0
    assert longest_increasing_subsequence([2, 0, 1]) == 2
    assert longest_increasing_subsequence([1, 1]) == 1


def test_score_points_rejects_repeated_blocks() -> None:
    with pytest.raises(SimError, match='distinct blocks'):
        score_points([0, 0, 0], [R, R])


def _pick(world: World, block: int) -> None:
    x, y, z = world.state.blocks[block]
    world.teleport(tcp=top_down_pose([x, y, z]))
    world.step(world.state.tcp, 0.0)


def _drop_over(world: World, box: int) -> None:
    x, y, _ = world.state.boxes[box]
    world.teleport(tcp=top_down_pose([x, y, 0.06]))
    world.step(world.state.tcp, 0.085)


def test_episode_scores_from_what_happened_to_each_block() -> None:
    world = World.from_seed(0)
    _pick(world, B)
    _drop_over(world, B)        # B sorted first
    _pick(world, R)
    _drop_over(world, R)        # then R: order B, R -> LIS 1
    _pick(world, G)
    _drop_over(world, B)        # G into the wrong box: 2 points
    score = score_episode(world.record, world.state)
    assert score.sorted_order == (B, R)
    assert score.block_points == (3, 2, 3)
    assert score.points == 5
    assert score.normalized == pytest.approx(5 / 9)


def test_closing_on_nothing_scores_zero() -> None:
    world = World.from_seed(0)
    world.step(world.state.tcp, 0.0)
    score = score_episode(world.record, world.state)
    assert score.points == 0
    assert world.record.empty_closes == 1
