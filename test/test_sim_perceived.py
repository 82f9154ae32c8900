"""The simulation-only ``perceived_state`` extra: a wrist-camera detector, no privileged state."""

from __future__ import annotations

import asyncio
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_sim_phone import FAST, TOKEN, ScriptedServer, bridge

from robopocket_ros.dataset import DataRoot, EpisodeReader
from robopocket_ros.dataset.reading.samples import SampleDataset
from robopocket_ros.demo.errors import DemoError
from robopocket_ros.demo.plan import DemoPlan
from robopocket_ros.domain.observation import Observation
from robopocket_ros.sim import (
    DEFAULT_DETECTOR,
    PERCEIVED_STATE_DIM,
    PERCEIVED_STATE_EXTRA,
    PERCEIVED_STATE_LABELS,
    PERCEIVED_STATE_SPEC,
    SIM_STATE_EXTRA,
    SIM_STATE_SPEC,
    Detector,
    SceneState,
    SimConfig,
    SimError,
    World,
    collect_corrections,
    encode_sim_state,
    evaluate,
    expert_demo,
    observe,
    sim_frame,
)
from robopocket_ros.sim.phone import SimPhone, SimPhoneConfig
from robopocket_ros.sim.recording import record_segments

START = 1_700_000_000 * 10**9
EXACT = Detector(noise_std=0.0, dropout=0.0)
"""The detector model without noise or dropouts: what it reports is the truth."""


def _true_relative(scene: SceneState) -> np.ndarray:
    """Each object's centre in the TCP frame (blocks, then boxes), from ``sim_state``."""
    v = encode_sim_state(scene)
    return np.concatenate([v[:15].reshape(3, 5)[:, :3], v[15:24].reshape(3, 3)])


def _split(vector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    per_object = np.asarray(vector, dtype=np.float64).reshape(6, 4)
    return per_object[:, 0], per_object[:, 1:]


def _with_object_at(scene: SceneState, optical_point: tuple[float, float, float]
                    ) -> SceneState:
    """``scene`` with the red block moved to a point given in the camera's optical frame."""
    cam = DEFAULT_DETECTOR.mount.optical_pose(scene.tcp)
    blocks = scene.blocks.copy()
    blocks[0] = cam[:3, :3] @ np.asarray(optical_point) + cam[:3, 3]
    return replace(scene, blocks=blocks)


def _hold_still(observations: list[Observation]) -> np.ndarray:
    out = np.zeros((len(observations), 16, 10), dtype=np.float32)
    out[:, :, 3] = 1.0
    out[:, :, 7] = 1.0
    out[:, :, 9] = 0.085
    return out


def test_labels_name_a_seen_flag_and_a_position_per_object() -> None:
    assert PERCEIVED_STATE_DIM == 24 == len(PERCEIVED_STATE_LABELS)
    assert PERCEIVED_STATE_LABELS[:4] == ('red_block_seen', 'red_block_x', 'red_block_y',
                                          'red_block_z')
    assert PERCEIVED_STATE_LABELS[-4] == 'blue_box_seen'
    assert not any(word in label for label in PERCEIVED_STATE_LABELS
                   for word in ('held', 'in_box', 'next', 'closed', 'width'))


def test_objects_outside_the_view_read_zero() -> None:
    scene = World.from_seed(7).state
    on_axis = _with_object_at(scene, (0.0, 0.0, 0.4))
    assert EXACT.in_view(on_axis)[0]
    cases = {
        'behind the camera': (0.0, 0.0, -0.3),
        'beyond max_range': (0.0, 0.0, EXACT.max_range + 0.05),
        'left of the image': (-0.5, 0.0, 0.05),
        'below the image': (0.0, 0.3, 0.1),
    }
    for where, point in cases.items():
        vector = EXACT.encode(_with_object_at(scene, point), 7)
        assert vector[:4].tolist() == [0.0, 0.0, 0.0, 0.0], where
    assert Detector(max_range=0.3).encode(on_axis, 7)[0] == 0.0


def test_in_view_the_noise_free_reading_is_the_true_relative_position() -> None:
    segment = expert_demo(11)
    hidden = 0
    for scene in segment.states:
        seen, positions = _split(EXACT.encode(scene, segment.seed))
        np.testing.assert_array_equal(seen > 0.5, EXACT.in_view(scene))
        truth = _true_relative(scene)
        np.testing.assert_allclose(positions[seen > 0.5], truth[seen > 0.5], atol=1e-6)
        assert not positions[seen < 0.5].any()
        hidden += int((seen < 0.5).sum())
    assert 0 < hidden < 6 * len(segment.states)     # some objects leave the view, not all


def test_noise_and_dropouts_have_the_documented_statistics() -> None:
    scene = World.from_seed(3).state
    assert DEFAULT_DETECTOR.in_view(scene).all()
    truth = _true_relative(scene)
    residuals, missed = [], 0
    draws = 3000
    for step in range(draws):
        seen, positions = _split(DEFAULT_DETECTOR.encode(replace(scene, step=step), 3))
        residuals.append(positions[seen > 0.5] - truth[seen > 0.5])
        missed += int((seen < 0.5).sum())
    errors = np.concatenate(residuals)
    sigma = DEFAULT_DETECTOR.noise_std
    assert np.abs(errors.mean(axis=0)).max() < 0.05 * sigma
    assert errors.std(axis=0) == pytest.approx([sigma] * 3, rel=0.05)
    assert missed / (6 * draws) == pytest.approx(DEFAULT_DETECTOR.dropout, abs=0.015)


def test_the_same_episode_and_step_give_the_same_reading() -> None:
    scene = World.from_seed(5).state
    first = DEFAULT_DETECTOR.encode(scene, 5)
    np.testing.assert_array_equal(first, DEFAULT_DETECTOR.encode(scene, 5))
    np.testing.assert_array_equal(first, Detector().encode(scene, 5))
    assert not np.array_equal(first, DEFAULT_DETECTOR.encode(scene, 6))
    assert not np.array_equal(first, DEFAULT_DETECTOR.encode(replace(scene, step=1), 5))
    assert first.dtype == np.float32 and first.shape == (PERCEIVED_STATE_DIM,)


def test_held_sorted_and_next_block_state_does_not_leak() -> None:
    segment = expert_demo(4)
    scene = next(s for s in segment.states if s.held == 0)
    reading = DEFAULT_DETECTOR.encode(scene, 4)
    others = [replace(scene, held=-1), replace(scene, held=2, closed=False),
              replace(scene, in_box=np.array([0, 1, 2])),
              replace(scene, in_box=np.array([2, -1, 0]), closed=True)]
    assert len({s.next_block for s in others}) > 1
    for other in others:
        np.testing.assert_array_equal(DEFAULT_DETECTOR.encode(other, 4), reading)


def test_a_bad_detector_or_extras_name_is_refused() -> None:
    with pytest.raises(SimError, match='dropout'):
        Detector(dropout=1.0)
    with pytest.raises(SimError, match='no extras stream'):
        sim_frame(World.from_seed(0).state, extras=('depth',))
    with pytest.raises(SimError, match='extras'):
        SimPhoneConfig(device='x', extras=('sim_state', 'sim_state'))


def test_evaluate_and_collect_corrections_observe_the_seeded_reading() -> None:
    seen: list[np.ndarray] = []

    def watch(observations: list[Observation]) -> np.ndarray:
        seen.extend(o.low_dim for o in observations)
        return _hold_still(observations)

    seeds = [20, 21]
    result = evaluate(watch, PERCEIVED_STATE_SPEC, seeds, max_steps=16)
    assert result.queries == 2 and len(seen) == 4
    assert all(v.shape == (10 + PERCEIVED_STATE_DIM,) for v in seen)
    for k, seed in enumerate(seeds):
        start = World.from_seed(seed).state
        np.testing.assert_array_equal(seen[k][10:], DEFAULT_DETECTOR.encode(start, seed))
    first = np.stack(seen)
    seen.clear()
    evaluate(watch, PERCEIVED_STATE_SPEC, seeds, max_steps=16)
    np.testing.assert_array_equal(np.stack(seen), first)   # same rollout, same readings

    run = collect_corrections(_hold_still, PERCEIVED_STATE_SPEC, [30])
    assert run.segments
    state = run.segments[0].states[0]                       # where the operator took over
    obs = observe(state, PERCEIVED_STATE_SPEC, SimConfig().robot_base_pose(), seed=30)
    np.testing.assert_array_equal(obs.low_dim[10:], DEFAULT_DETECTOR.encode(state, 30))


def test_a_synthesised_demo_reads_back_with_the_perceived_extra(tmp_path: Path) -> None:
    root = DataRoot(tmp_path)
    root.acquire()
    segment = expert_demo(9)
    [record] = record_segments(root, [segment], device='sim_a', user='expert', task='sort',
                               robot_base=SimConfig().robot_base_pose(), start_ns=START,
                               prefix='demo', extras=(PERCEIVED_STATE_EXTRA,))
    with EpisodeReader(record) as reader:
        frames = reader.frames(images=False)
    assert len(frames) == len(segment.states)
    for frame, state in zip(frames, segment.states, strict=True):
        assert set(frame.extras) == {PERCEIVED_STATE_EXTRA}
        np.testing.assert_array_equal(frame.extras[PERCEIVED_STATE_EXTRA],
                                      DEFAULT_DETECTOR.encode(state, 9))
    dataset = SampleDataset([record], PERCEIVED_STATE_SPEC)
    assert dataset[0]['low_dim'].shape[-1] == 10 + PERCEIVED_STATE_DIM


def test_the_sim_phone_streams_the_extras_of_its_config() -> None:
    sink = ScriptedServer()
    config = SimPhoneConfig(device='pocket_p', expert=FAST, image_every=0,
                            extras=(PERCEIVED_STATE_EXTRA,))
    with bridge(sink) as server:
        phone = SimPhone(server.url, TOKEN, config)

        async def record() -> object:
            async with phone:
                return await phone.record_demo(12)

        demo = asyncio.run(record())
    assert demo.ack.status == 'saved'
    frames = sink.frames['pocket_p']
    assert frames and all(set(f.extras) == {PERCEIVED_STATE_EXTRA} for f in frames)
    for frame in frames[::5]:
        state = phone.state_of(frame.seq)
        assert state is not None
        np.testing.assert_array_equal(np.asarray(frame.extras[PERCEIVED_STATE_EXTRA],
                                                 np.float32),
                                      phone.detector.encode(state, 12))


def test_demo_plan_obs_kinds() -> None:
    for obs in ('state', 'sim_state'):
        plan = DemoPlan.quick(obs=obs)
        assert plan.spec() == SIM_STATE_SPEC and plan.sim_extras() == (SIM_STATE_EXTRA,)
        assert dict(plan.policy_config().extras_dims) == {SIM_STATE_EXTRA: 29}
    perceived = DemoPlan.default(obs='perceived_state')
    assert perceived.spec() == PERCEIVED_STATE_SPEC
    assert perceived.sim_extras() == (PERCEIVED_STATE_EXTRA,)
    assert dict(perceived.policy_config().extras_dims) == {PERCEIVED_STATE_EXTRA: 24}
    assert DemoPlan(obs='image').policy_config().extras_dims == {}
    with pytest.raises(DemoError, match='perceived_state'):
        DemoPlan(obs='camera')  # type: ignore[arg-type]
