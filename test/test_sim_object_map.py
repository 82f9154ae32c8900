"""The ``object_map`` extra: a phone's memory of its own detections, and no leak."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from robopocket_ros.dataset import DataRoot, EpisodeMeta
from robopocket_ros.dataset.reading.samples import SampleDataset
from robopocket_ros.demo.plan import DemoPlan
from robopocket_ros.geometry import invert
from robopocket_ros.sim import (
    DEFAULT_DETECTOR,
    OBJECT_MAP_DIM,
    OBJECT_MAP_EXTRA,
    OBJECT_MAP_SPEC,
    PERCEIVED_STATE_EXTRA,
    ObjectMap,
    SceneState,
    SimConfig,
    SimError,
    SimSensors,
    collect_corrections,
    expert_demo,
    observe,
)
from robopocket_ros.sim.object_map import (
    MAP_RELATIONS_DIM,
    MAP_RELATIONS_EXTRA,
    MAP_RELATIONS_LABELS,
    MAX_AGE_S,
)
from robopocket_ros.sim.recording import segment_messages

SEED = 2_000_017
START = 1_700_000_000 * 10**9


def _moved(scene: SceneState, obj: int, by: np.ndarray) -> SceneState:
    """``scene`` with object ``obj`` (blocks 0-2, boxes 3-5) shifted by ``by`` (world)."""
    if obj < 3:
        blocks = scene.blocks.copy()
        blocks[obj] += by
        return replace(scene, blocks=blocks)
    boxes = scene.boxes.copy()
    boxes[obj - 3] += by
    return replace(scene, boxes=boxes)


def _per_object(vector: np.ndarray) -> np.ndarray:
    return np.asarray(vector, dtype=np.float64).reshape(6, 5)


def test_moving_an_object_the_camera_has_not_seen_again_changes_nothing_until_it_is_seen():
    states = expert_demo(SEED).states
    # an object that leaves the detections for a while after it was seen: the first frame
    # from which it goes unreported for at least 5 steps
    flags = np.array([DEFAULT_DETECTOR.encode(s, SEED).reshape(6, 4)[:, 0] for s in states])
    start = obj = None
    for k in range(1, len(states) - 5):
        unseen = np.flatnonzero((flags[k:k + 5] == 0).all(axis=0) & (flags[:k] == 1).any(0))
        if unseen.size:
            start, obj = k, int(unseen[0])
            break
    assert start is not None, 'no object goes out of view in this demo'
    # the shift that keeps it out of the detections longest (a move can bring it into view)
    shifts = [np.array([dx, dy, 0.0]) for dx in (-0.06, -0.03, 0.03, 0.06)
              for dy in (-0.06, -0.03, 0.03, 0.06)]

    def unseen_for(shift: np.ndarray) -> int:
        for n, scene in enumerate(states[start:]):
            if any(DEFAULT_DETECTOR.encode(s, SEED).reshape(6, 4)[obj, 0]
                   for s in (scene, _moved(scene, obj, shift))):
                return n
        return len(states) - start

    shift = max(shifts, key=unseen_for)
    both = [OBJECT_MAP_EXTRA, MAP_RELATIONS_EXTRA]       # the map, and what is read off it
    truth, changed = SimSensors(both, SEED), SimSensors(both, SEED)
    for scene in states[:start]:
        assert np.array_equal(truth.read(scene)[OBJECT_MAP_EXTRA],
                              changed.read(scene)[OBJECT_MAP_EXTRA])
    compared, seen_again = 0, False
    for scene in states[start:]:
        moved = _moved(scene, obj, shift)
        read_a, read_b = truth.read(scene), changed.read(moved)
        a, b = read_a[OBJECT_MAP_EXTRA], read_b[OBJECT_MAP_EXTRA]
        if any(DEFAULT_DETECTOR.encode(s, SEED).reshape(6, 4)[obj, 0] > 0.5
               for s in (scene, moved)):
            seen_again = True
        if not seen_again:
            assert np.array_equal(a, b), f'step {scene.step}: the map saw an unseen change'
            assert np.array_equal(read_a[MAP_RELATIONS_EXTRA], read_b[MAP_RELATIONS_EXTRA])
            compared += 1
        else:
            others = np.delete(np.arange(6), obj)
            assert np.array_equal(_per_object(a)[others], _per_object(b)[others])
            assert not np.array_equal(_per_object(a)[obj], _per_object(b)[obj])
            break
    assert compared >= 5
    assert seen_again, 'the moved object was never seen again: the test proved nothing'


def test_the_map_remembers_where_an_object_was_seen_and_how_long_ago():
    states = expert_demo(SEED).states
    memory = ObjectMap()
    tcp0 = states[0].tcp
    first = memory.update(DEFAULT_DETECTOR.encode(states[0], SEED), tcp0, 0.0)
    seen0 = DEFAULT_DETECTOR.encode(states[0], SEED).reshape(6, 4)
    rows = _per_object(first)
    assert np.array_equal(rows[:, 0], seen0[:, 0])
    assert np.allclose(rows[seen0[:, 0] > 0, 1:4], seen0[seen0[:, 0] > 0, 1:])
    assert np.all(rows[seen0[:, 0] > 0, 4] == 0.0)
    assert np.all(rows[seen0[:, 0] == 0, 4] == MAX_AGE_S)
    # nothing detected afterwards: every known object keeps its world position, seen from
    # the new TCP pose, and ages
    nothing = np.zeros(24)
    later = states[30].tcp
    rows = _per_object(memory.update(nothing, later, 2.5))
    known = seen0[:, 0] > 0
    world = seen0[known, 1:] @ tcp0[:3, :3].T + tcp0[:3, 3]
    to_tcp = invert(later)
    assert np.allclose(rows[known, 1:4], world @ to_tcp[:3, :3].T + to_tcp[:3, 3])
    assert np.allclose(rows[known, 4], 2.5)
    assert np.all(rows[~known, :4] == 0.0)
    with pytest.raises(SimError, match='max_age_s'):
        ObjectMap(max_age_s=0.0)


def test_sensors_read_the_same_frame_twice_without_changing_the_memory():
    states = expert_demo(SEED).states
    sensors = SimSensors([OBJECT_MAP_EXTRA, PERCEIVED_STATE_EXTRA], SEED)
    for scene in states[:10]:
        sensors.note(scene)
    once = sensors.read(states[10])
    twice = sensors.read(states[10])
    assert once[OBJECT_MAP_EXTRA].shape == (OBJECT_MAP_DIM,)
    assert np.array_equal(once[OBJECT_MAP_EXTRA], twice[OBJECT_MAP_EXTRA])
    with pytest.raises(SimError, match='no extras stream'):
        SimSensors(['depth'])
    # an observation built without the episode's sensors knows only its own frame
    alone = observe(states[10], OBJECT_MAP_SPEC, SimConfig().robot_base_pose(), seed=SEED)
    warm = observe(states[10], OBJECT_MAP_SPEC, SimConfig().robot_base_pose(),
                   sensors=sensors)
    assert alone.low_dim.shape == warm.low_dim.shape == (10 + OBJECT_MAP_DIM,)


def test_a_correction_take_records_the_memory_the_phone_had_when_it_began(tmp_path):
    plan = DemoPlan.quick(obs='object_map')
    assert plan.sim_extras() == (OBJECT_MAP_EXTRA,) and plan.spec() == OBJECT_MAP_SPEC

    def drift(observations):   # a policy that only drifts: the operator takes over at once
        actions = np.zeros((len(observations), 16, 10), np.float32)
        actions[..., 0] = np.linspace(0.01, 0.16, 16)
        actions[..., 3] = actions[..., 7] = 1.0
        actions[..., 9] = 0.085
        return actions

    run = collect_corrections(drift, OBJECT_MAP_SPEC, [SEED], SimConfig(), max_steps=120)
    late = [s for s in run.segments if len(s.context) > 0]
    assert late, 'no correction began after the episode start'
    segment = late[0]
    sensors = SimSensors([OBJECT_MAP_EXTRA], SEED)
    for scene in segment.context:
        sensors.note(scene)
    expected = sensors.read(segment.states[0])[OBJECT_MAP_EXTRA]
    meta = EpisodeMeta(episode_id='c-0', device='sim_pocket_0', start_ns=START)
    messages = list(segment_messages(segment, meta, SimConfig().robot_base_pose(),
                                     extras=(OBJECT_MAP_EXTRA,)))
    assert any(topic.endswith('extras/object_map') for topic, *_ in messages)
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    try:
        from robopocket_ros.sim.recording import record_segments
        records = record_segments(root, [segment], device='sim_pocket_0', user='t',
                                  task='block_sorting', robot_base=SimConfig().robot_base_pose(),
                                  start_ns=START, prefix='c', extras=(OBJECT_MAP_EXTRA,))
    finally:
        root.release()
    data = SampleDataset(records, OBJECT_MAP_SPEC, 16, 0.1)
    assert data.extras_dims == {OBJECT_MAP_EXTRA: OBJECT_MAP_DIM}
    assert np.allclose(data.low_dim[0, 10:], expected, atol=1e-6)


def test_the_relations_read_off_the_map_match_the_task_state_along_expert_demos() -> None:
    """What the phone concludes from its own map (a block in its box, a block between the
    fingers) agrees with the simulator's truth on nearly every frame, and starts empty."""
    agree, frames = np.zeros(MAP_RELATIONS_DIM), 0
    for seed in (SEED, SEED + 1, SEED + 2):
        sensors = SimSensors([MAP_RELATIONS_EXTRA], seed)
        for k, scene in enumerate(expert_demo(seed).states):
            relations = sensors.read(scene)[MAP_RELATIONS_EXTRA]
            truth = np.concatenate([scene.in_own_box, np.arange(3) == scene.held])
            if k == 0:
                assert not relations.any()
            agree += relations == truth
            frames += 1
    assert (agree / frames).min() > 0.9, dict(zip(MAP_RELATIONS_LABELS, agree / frames,
                                                   strict=True))
