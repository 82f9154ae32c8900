"""Training samples: 10 Hz resampling, exact action labels, masks, dropped windows, stats."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from dataset_helpers import (
    frame_messages,
    jpeg_of,
    make_meta,
    pose_at,
    robot_base_message,
    validity_message,
    write_episode,
)

from robopocket_ros.dataset import DataRoot, DatasetError, EpisodeRecord
from robopocket_ros.dataset.reading.samples import SampleDataset
from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.geometry import pose9_from_matrix

DEV = 'pocket_left'
T0 = 1_700_000_000_000_000_000
PERIOD = 33_333_333  # 30 Hz
YAW = np.pi / 2      # the TCP faces +y: a world step along +x is -y in the TCP frame
IDENTITY_R6 = pose9_from_matrix(np.eye(4))[3:].astype(np.float32)
LOW_DIM = ObservationSpec(image_size=None, tcp_pose=True, gripper=True)


@pytest.fixture
def root(tmp_path: Path) -> Iterator[DataRoot]:
    data = DataRoot(tmp_path / 'data')
    data.acquire()
    yield data
    data.release()


def episode(root: DataRoot, name: str, n: int = 30, invalid: tuple[int, ...] = (),
            images: bool = False, base: bool = False, extras: bool = False,
            start: int = T0) -> EpisodeRecord:
    """``n`` 30 Hz frames moving 1 cm per frame along world x, width 1 mm per frame."""
    msgs = []
    for i in range(n):
        stamp = start + i * PERIOD
        msgs += frame_messages(DEV, stamp, pose_at(0.01 * i, yaw=YAW), 0.001 * i,
                               jpeg_of(8 * i) if images else None,
                               {'force': [float(i), 2.0 * i]} if extras else None)
    if invalid:
        msgs.append(validity_message(DEV, [(i, start + i * PERIOD, False) for i in invalid],
                                     start + n * PERIOD))
    if base:
        msgs.append(robot_base_message(DEV, pose_at(0.4, 0.1), start))
    return write_episode(root, make_meta(name, start_ns=start), msgs)


def expected_action(k: int, steps: int) -> np.ndarray:
    """Tick k holds frame 3k; step j is tick k+1+j: 3 cm per tick along -y of the TCP."""
    action = np.zeros((16, 10), dtype=np.float32)
    for j in range(steps):
        action[j, :3] = [0.0, -0.03 * (j + 1), 0.0]
        action[j, 3:9] = IDENTITY_R6
        action[j, 9] = 0.003 * (k + 1 + j)
    return action


def test_actions_are_the_next_16_ticks_relative_to_the_current_pose(root: DataRoot) -> None:
    ds = SampleDataset([episode(root, 'ep')], LOW_DIM, pred_horizon=16)
    # 30 frames = 10 ticks (0..900 ms); the last tick has no future and is left out.
    assert len(ds) == 9
    assert ds.stamp_ns.tolist() == [T0 + k * 100_000_000 for k in range(9)]
    for k in range(9):
        item = ds[k]
        steps = 9 - k
        np.testing.assert_allclose(item['action'].numpy(), expected_action(k, steps),
                                   atol=1e-6)
        assert item['action_mask'].tolist() == [True] * steps + [False] * (16 - steps)
        assert item['action'].dtype == torch.float32
        assert item['action_mask'].dtype == torch.bool


def test_low_dim_is_the_tcp_pose_in_the_robot_base_frame_and_the_width(root: DataRoot) -> None:
    ds = SampleDataset([episode(root, 'ep', base=True)], LOW_DIM)
    low = ds[2]['low_dim'].numpy()
    # tick 2 = frame 6: tcp (0.06, 0, 0.3) yaw 90°, base (0.4, 0.1, 0.3) → (-0.34, -0.1, 0)
    assert low.shape == (10,)
    np.testing.assert_allclose(low[:3], [-0.34, -0.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(low[3:9], pose9_from_matrix(pose_at(0.0, yaw=YAW))[3:],
                               atol=1e-6)
    assert low[9] == pytest.approx(0.006)
    world = SampleDataset([episode(root, 'ep2', base=True, start=T0 + 10**10)], LOW_DIM,
                          use_robot_base=False)
    np.testing.assert_allclose(world[2]['low_dim'].numpy()[:3], [0.06, 0.0, 0.3], atol=1e-6)


def test_windows_touching_an_invalid_frame_are_dropped(root: DataRoot) -> None:
    ds = SampleDataset([episode(root, 'ep', invalid=(14,))], LOW_DIM)
    # every window runs to the end (frame 27); those starting at frames 0..12 span frame 14
    assert ds.stamp_ns.tolist() == [T0 + k * 100_000_000 for k in (5, 6, 7, 8)]
    assert ds.dropped_invalid == 5
    np.testing.assert_allclose(ds[0]['action'].numpy(), expected_action(5, 4), atol=1e-6)


def test_image_and_extras_observations_follow_the_spec(root: DataRoot) -> None:
    spec = ObservationSpec(image_size=8, tcp_pose=False, gripper=True, extras=('force',))
    ds = SampleDataset([episode(root, 'ep', images=True, extras=True)], spec)
    assert ds.extras_dims == {'force': 2}
    item = ds[1]  # tick 1 = frame 3
    assert item['image'].shape == (3, 8, 8) and item['image'].dtype == torch.uint8
    assert np.abs(item['image'].numpy().astype(int) - 24).max() <= 1
    np.testing.assert_allclose(item['low_dim'].numpy(), [0.003, 3.0, 6.0], atol=1e-6)


def test_images_that_only_start_like_a_jpeg_cost_their_windows_not_the_dataset(
        root: DataRoot) -> None:
    """A take saved complete with junk after ``FF D8 FF`` (the bridge checks only the start
    bytes) leaves out the windows it observes, and every other sample trains."""
    spec = ObservationSpec(image_size=8, tcp_pose=True, gripper=True)
    good = episode(root, 'good', images=True)
    msgs = []
    for i in range(30):
        stamp = T0 + 10**10 + i * PERIOD
        junk = b'\xff\xd8\xff' + b'<html>not a jpeg</html>' if i % 3 == 0 else jpeg_of(8 * i)
        msgs += frame_messages(DEV, stamp, pose_at(0.01 * i, yaw=YAW), 0.001 * i, junk)
    bad = write_episode(root, make_meta('junk', start_ns=T0 + 10**10), msgs)
    alone = len(SampleDataset([good], spec))
    ds = SampleDataset([good, bad], spec)
    assert ds.episode_ids == ['good', 'junk']
    assert len(ds) == alone         # junk's ticks each observe frame 3k: every one is junk
    assert ds.dropped_unobservable >= 9


def test_missing_extras_are_refused_with_their_names(root: DataRoot) -> None:
    spec = ObservationSpec(image_size=None, extras=('touch',))
    with pytest.raises(DatasetError, match=r"episode ep: .*lacks extras 'touch'"):
        SampleDataset([episode(root, 'ep')], spec)


def test_stats_cover_masked_in_steps_only(root: DataRoot) -> None:
    ds = SampleDataset([episode(root, 'ep')], LOW_DIM)
    stats = ds.stats()
    assert (stats.samples, stats.action_steps) == (9, 45)  # 9 + 8 + ... + 1
    # y runs from -0.03 (one tick ahead) to -0.27 (nine ticks ahead); masked zeros excluded
    assert stats.action_min[1] == pytest.approx(-0.27)
    assert stats.action_max[1] == pytest.approx(-0.03)
    assert stats.action_min[9] == pytest.approx(0.003) and stats.action_max[9] == \
        pytest.approx(0.027)
    steps = np.concatenate([expected_action(k, 9 - k)[:9 - k] for k in range(9)])
    np.testing.assert_allclose(stats.action_mean, steps.mean(0), atol=1e-6)
    np.testing.assert_allclose(stats.action_std, steps.std(0), atol=1e-6)
    assert stats.low_dim_min[0] == pytest.approx(0.0)
    assert stats.low_dim_max[0] == pytest.approx(0.24)


def test_dataset_is_deterministic_across_builds(root: DataRoot) -> None:
    eps = [episode(root, 'a', images=True), episode(root, 'b', n=20, start=T0 + 10**10,
                                                    images=True)]
    spec = ObservationSpec(image_size=8)
    one, two = SampleDataset(eps, spec), SampleDataset(eps, spec)
    assert one.episode_ids == ['a', 'b']
    assert one.episode_index.tolist() == [0] * 9 + [1] * 6
    for name in ('low_dim', 'image', 'action', 'action_mask', 'stamp_ns'):
        assert np.array_equal(getattr(one, name), getattr(two, name))


def test_dataloader_collates_items(root: DataRoot) -> None:
    ds = SampleDataset([episode(root, 'ep')], LOW_DIM)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4)))
    assert batch['low_dim'].shape == (4, 10)
    assert batch['action'].shape == (4, 16, 10)
    assert batch['action_mask'].shape == (4, 16)
