"""The bimanual policy: rig episode bags in, both arms' observations and 20-value actions,
a trained checkpoint out; single-arm checkpoints keep loading and predicting as before."""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import torch
import yaml
from dataset_helpers import (
    Message,
    frame_messages,
    jpeg_of,
    line_episode,
    make_meta,
    pose_at,
    robot_base_message,
    write_episode,
)
from policy_helpers import IDENTITY_R6D, random_observations, tiny_pose_checkpoint

from robopocket_ros.cli import main
from robopocket_ros.dataset import DataRoot, EpisodeReader, EpisodeRecord
from robopocket_ros.dataset.reading.pairing import paired_rig_frames
from robopocket_ros.dataset.reading.samples import SampleDataset
from robopocket_ros.domain.actions import decode_arm_actions
from robopocket_ros.domain.observation import ObservationSpec, build_observation
from robopocket_ros.geometry import pose9_from_matrix
from robopocket_ros.policy import Checkpoint, DiffusionPolicy, PolicyConfig
from robopocket_ros.policy.errors import PolicyConfigError
from robopocket_ros.training.online import EpisodePool

LEFT, RIGHT = 'pocket_left', 'pocket_right'
T0 = 10**18
PERIOD = 33_333_333
YAW = np.pi / 2
SPEC = ObservationSpec(image_size=16, arms=('left', 'right'))
BASE_L, BASE_R = pose_at(-0.5, z=0.0), pose_at(0.0, 1.0, 0.0)
TINY = {
    'policy': {
        'observation': {'image_size': 16, 'arms': ['left', 'right']},
        'action_dim': 20, 'pred_horizon': 8, 'exec_horizon': 4,
        'encoder': {'widths': [8, 16], 'blocks': [1, 1], 'groups': 4},
        'down_dims': [16, 32], 'step_embed_dim': 16, 'n_groups': 4,
    },
    'train': {'batch_size': 8, 'checkpoint_every': 0, 'warmup_steps': 0},
}


@pytest.fixture(autouse=True)
def _threads() -> None:
    torch.set_num_threads(1)


def left_pose(i: int) -> npt.NDArray[np.float64]:
    """The left TCP at frame ``i``: 1 cm per frame along x."""
    return pose_at(0.01 * i)


def right_pose(i: int) -> npt.NDArray[np.float64]:
    """The right TCP at frame ``i``: 0.4 m left of the left TCP's start, turned 90°,
    1 cm per frame along y."""
    return pose_at(0.0, 0.4 + 0.01 * i, yaw=YAW)


def rig_messages(start: int, n: int = 40) -> list[Message]:
    """Both arms of a take: the right phone's frames 3 ms after the left's, grey 50 / 200."""
    out = [robot_base_message(LEFT, BASE_L, start), robot_base_message(RIGHT, BASE_R, start)]
    for i in range(n):
        stamp = start + i * PERIOD
        out += frame_messages(LEFT, stamp, left_pose(i), 0.001 * i, jpeg_of(50))
        out += frame_messages(RIGHT, stamp + 3_000_000, right_pose(i), 0.002 * i, jpeg_of(200))
    return sorted(out, key=lambda m: m[3])


@pytest.fixture
def data_root(tmp_path: Path) -> DataRoot:
    """Two rig takes and one single-phone episode."""
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    try:
        for i in range(2):
            start = T0 + i * 10**10
            write_episode(root, make_meta(f'rig{i}', start_ns=start, devices=(LEFT, RIGHT),
                                          rig='bench', arm='left'), rig_messages(start))
        write_episode(root, make_meta('single', start_ns=T0 + 3 * 10**10),
                      line_episode(LEFT, T0 + 3 * 10**10, 40))
    finally:
        root.release()
    return root


def episode(root: DataRoot, episode_id: str) -> EpisodeRecord:
    """The record of one episode of the root."""
    return next(r for r in root.episodes() if r.meta.episode_id == episode_id)


def test_rig_samples_hold_both_arms_observations_and_actions(data_root: DataRoot) -> None:
    ds = SampleDataset(data_root.episodes(), SPEC, pred_horizon=8)
    assert ds.skipped == ['single'] and len(ds.episode_ids) == 2
    assert ds.low_dim.shape == (len(ds), 9 + 9 + 9 + 2)
    assert ds.action.shape == (len(ds), 8, 20)
    assert ds.image is not None and ds.image.shape == (len(ds), 3, 16, 32)
    assert abs(int(ds.image[0, :, :, :16].mean()) - 50) <= 2        # left camera, then right
    assert abs(int(ds.image[0, :, :, 16:].mean()) - 200) <= 2

    low = ds.low_dim[0]                                             # tick 0: frame 0 of each
    np.testing.assert_allclose(low[:9], [0.5, 0, 0.3, *IDENTITY_R6D], atol=1e-6)
    turned = pose9_from_matrix(pose_at(0.0, 0.0, 0.0, yaw=YAW))[3:]
    np.testing.assert_allclose(low[9:18], [0.0, -0.6, 0.3, *turned], atol=1e-6)
    np.testing.assert_allclose(low[18:27], [0.0, 0.4, 0.0, *turned], atol=1e-6)  # right in left
    np.testing.assert_allclose(low[27:], [0.0, 0.0], atol=1e-6)

    # the tick k + 1 of a 10 Hz window is frame 3 (k + 1) of each arm
    (left, widths_l), (right, widths_r) = decode_arm_actions(
        [left_pose(0), right_pose(0)], ds.action[0])
    steps = np.arange(1, 9)
    np.testing.assert_allclose(left[:, 0, 3], 0.03 * steps, atol=1e-5)
    np.testing.assert_allclose(right[:, 1, 3], 0.4 + 0.03 * steps, atol=1e-5)
    np.testing.assert_allclose(right[:, :3, :3], np.broadcast_to(right_pose(0)[:3, :3],
                                                                 (8, 3, 3)), atol=1e-5)
    np.testing.assert_allclose(widths_l, 0.003 * steps, atol=1e-6)
    np.testing.assert_allclose(widths_r, 0.006 * steps, atol=1e-6)


def test_a_single_arm_spec_skips_rig_takes_unless_an_arm_is_named(data_root: DataRoot) -> None:
    single = ObservationSpec(image_size=None)
    ds = SampleDataset(data_root.episodes(), single, pred_horizon=8)
    assert ds.skipped == ['rig0', 'rig1'] and ds.episode_ids == ['single']
    right = SampleDataset([episode(data_root, 'rig0')], single, pred_horizon=8, device=RIGHT)
    assert right.action.shape[1:] == (8, 10) and right.low_dim.shape[1] == 10


def test_pairs_further_apart_than_the_slack_are_invalid(data_root: DataRoot) -> None:
    rig = episode(data_root, 'rig0')
    with EpisodeReader(rig) as reader:
        left, right = reader.frames(LEFT, images=False), reader.frames(RIGHT, images=False)
    paired_l, paired_r = paired_rig_frames(left, right[:20])
    assert [f.stamp_ns for f in paired_r[:20]] == [f.stamp_ns for f in right[:20]]
    valid = [a.valid and b.valid for a, b in zip(paired_l, paired_r, strict=True)]
    assert valid == [True] * 21 + [False] * 19   # left 20 is 30 ms from right 19, left 21 63 ms


def test_bimanual_config_needs_20_action_values() -> None:
    with pytest.raises(PolicyConfigError, match='set action_dim 20'):
        PolicyConfig(observation=SPEC)
    with pytest.raises(PolicyConfigError, match='two different names'):
        PolicyConfig.from_dict({'observation': {'arms': ['left']}})


def test_train_a_bimanual_policy_on_rig_takes_and_predict_both_arms(
        data_root: DataRoot, tmp_path: Path) -> None:
    config = tmp_path / 'bimanual.yaml'
    config.write_text(yaml.safe_dump(TINY))
    out = tmp_path / 'bimanual.ckpt'
    with pytest.raises(SystemExit) as exit_info:
        main(['train', str(data_root.root), '--config', str(config), '--out', str(out),
              '--steps', '3', '--no-progress', '--device', 'cpu'])
    assert exit_info.value.code in (0, None)
    ckpt = Checkpoint.load(out)
    assert ckpt.config.observation.arms == ('left', 'right') and ckpt.config.action_dim == 20
    policy = DiffusionPolicy.from_checkpoint(ckpt, device='cpu')

    rig = episode(data_root, 'rig1')
    with EpisodeReader(rig) as reader:
        left, right = reader.frames(LEFT), reader.frames(RIGHT)
        bases = {'left': reader.robot_base(LEFT), 'right': reader.robot_base(RIGHT)}
    frames = {'left': left[5], 'right': right[5]}
    obs = build_observation(ckpt.config.observation, frames, bases)
    later = build_observation(ckpt.config.observation, {'left': left[30], 'right': right[30]},
                              bases)
    assert obs.image is not None and obs.image.shape == (16, 32, 3)
    actions = policy.predict([obs, later], seed=1)
    assert actions.shape == (2, 8, 20)
    # each row's two views are encoded for that row alone
    np.testing.assert_allclose(actions[0], policy.predict([obs], seed=1)[0], atol=1e-5)
    arms = decode_arm_actions([frames['left'].tcp_pose, frames['right'].tcp_pose], actions[0])
    assert [(p.shape, w.shape) for p, w in arms] == [((8, 4, 4), (8,))] * 2

    pool = EpisodePool(ckpt)                  # the online finetuner's per-episode samples
    assert pool.add(rig) > 0 and pool.add(data_root.episodes()[-1]) == 0
    batch, owners = pool.draw(np.random.default_rng(0), 4)
    assert batch['action'].shape == (4, 8, 20) and set(owners) == {'rig1'}


def _as_old_file(ckpt: Checkpoint) -> bytes:
    """The checkpoint as written before bimanual specs: no ``arms`` in its config."""
    raw = ckpt.to_bytes()
    (size,) = struct.unpack('>Q', raw[8:16])
    header, payload = json.loads(raw[16:16 + size]), raw[16 + size:]
    del header['config']['observation']['arms']
    del header['sha256']
    body = json.dumps(header, sort_keys=True, separators=(',', ':')).encode()
    header['sha256'] = hashlib.sha256(body + payload).hexdigest()
    head = json.dumps(header, separators=(',', ':')).encode()
    return raw[:8] + struct.pack('>Q', len(head)) + head + payload


def test_an_old_single_arm_checkpoint_loads_and_predicts_the_same() -> None:
    ckpt = tiny_pose_checkpoint('old')
    old = Checkpoint.from_bytes(_as_old_file(ckpt))
    assert old.config == ckpt.config and old.config.observation.arms == ()
    obs = random_observations(old.config, 3)
    want = DiffusionPolicy.from_checkpoint(ckpt, device='cpu').predict(obs, seed=7)
    got = DiffusionPolicy.from_checkpoint(old, device='cpu').predict(obs, seed=7)
    assert got.shape == (3, 16, 10)
    np.testing.assert_array_equal(got, want)
