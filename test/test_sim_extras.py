"""The simulation-only ``sim_state`` extra is relative to the gripper."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from robopocket_ros.sim import (
    SIM_STATE_DIM,
    SIM_STATE_LABELS,
    SceneState,
    SimError,
    World,
    decode_sim_state,
    encode_sim_state,
    top_down_pose,
)


def _moved(scene: SceneState, transform: np.ndarray) -> SceneState:
    rot, t = transform[:3, :3], transform[:3, 3]
    return replace(scene, tcp=transform @ scene.tcp, blocks=scene.blocks @ rot.T + t,
                   boxes=scene.boxes @ rot.T + t)


def _holding_scene() -> SceneState:
    world = World.from_seed(5)
    x, y, z = world.state.blocks[1]
    world.teleport(tcp=top_down_pose([x, y, z]))
    world.step(world.state.tcp, 0.0)
    return world.step(top_down_pose([x + 0.05, y - 0.02, 0.1], yaw=0.4), 0.0)


def test_sim_state_is_unchanged_by_a_common_translation() -> None:
    scene = _holding_scene()
    shift = np.eye(4)
    shift[:3, 3] = (0.3, -0.7, 0.25)
    assert encode_sim_state(_moved(scene, shift)) == pytest.approx(
        encode_sim_state(scene), abs=1e-6)


def test_sim_state_is_unchanged_by_a_common_turn_about_the_vertical() -> None:
    scene = _holding_scene()
    turn = top_down_pose([0.1, 0.2, 0.0], yaw=1.1) @ np.diag([1.0, -1.0, -1.0, 1.0])
    assert turn[:3, :3] @ [0, 0, 1] == pytest.approx([0, 0, 1])
    assert encode_sim_state(_moved(scene, turn)) == pytest.approx(
        encode_sim_state(scene), abs=1e-6)


def test_sim_state_changes_when_only_the_gripper_moves() -> None:
    scene = _holding_scene()
    shift = np.eye(4)
    shift[:3, 3] = (0.1, 0.0, 0.0)
    moved = replace(scene, tcp=shift @ scene.tcp)
    red = [SIM_STATE_LABELS.index(f'red_block_{a}') for a in 'xyz']
    delta = encode_sim_state(moved)[red] - encode_sim_state(scene)[red]
    # TCP axes: x = (-cos 0.4, -sin 0.4, 0), y = (-sin 0.4, cos 0.4, 0), z down.
    assert delta == pytest.approx([0.1 * math.cos(0.4), 0.1 * math.sin(0.4), 0.0], abs=1e-6)


def test_sim_state_flags_say_what_is_held_sorted_and_next() -> None:
    scene = replace(_holding_scene(), in_box=np.array([0, -1, -1]))
    vec = encode_sim_state(scene)
    assert vec.shape == (SIM_STATE_DIM,) and vec.dtype == np.float32
    flags = {name: float(vec[SIM_STATE_LABELS.index(name)]) for name in (
        'red_held', 'green_held', 'red_in_box', 'green_in_box', 'next_red', 'next_green',
        'gripper_closed')}
    assert flags == {'red_held': 0.0, 'green_held': 1.0, 'red_in_box': 1.0,
                     'green_in_box': 0.0, 'next_red': 0.0, 'next_green': 1.0,
                     'gripper_closed': 1.0}


def test_sim_state_decodes_to_tcp_frame_positions() -> None:
    scene = _holding_scene()
    view = decode_sim_state(encode_sim_state(scene))
    inv = np.linalg.inv(scene.tcp)
    assert view.boxes == pytest.approx(scene.boxes @ inv[:3, :3].T + inv[:3, 3], abs=1e-6)
    assert view.held == 1 and view.closed and view.in_own_box.tolist() == [False] * 3


def test_decoding_a_vector_of_the_wrong_length_fails() -> None:
    with pytest.raises(SimError, match='29 values'):
        decode_sim_state(np.zeros(28))
