"""Online finetuning core: 50/50 batches, sync every N steps, resume, clean data only, idling."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from dataset_helpers import line_episode, make_meta, write_episode

from robopocket_ros.dataset import DataRoot
from robopocket_ros.dataset.reading.samples import SampleDataset
from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.policy import DiffusionModel, Normalizer, PolicyConfig
from robopocket_ros.policy.checkpoint import Checkpoint
from robopocket_ros.training.online import OnlineConfig, OnlineFinetuner

SPEC = ObservationSpec(image_size=None, tcp_pose=True, gripper=True)
START = 10**18
SECOND = 10**9


def _record(root: DataRoot, episode_id: str, kind: str, frames: int, start_s: int,
            status: str = 'complete') -> None:
    meta = make_meta(episode_id, start_ns=START + start_s * SECOND, kind=kind)
    write_episode(root, meta, line_episode('pocket_left', meta.start_ns, frames, images=False),
                  status)


@pytest.fixture
def data_root(tmp_path: Path) -> DataRoot:
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    _record(root, 'demo_a', 'demo', 60, 0)
    _record(root, 'demo_b', 'demo', 60, 10)
    return root


@pytest.fixture
def base_checkpoint(tmp_path: Path, data_root: DataRoot) -> Path:
    demos = SampleDataset(data_root.episodes(kind='demo'), SPEC)
    config = PolicyConfig(observation=SPEC, down_dims=(16, 32), step_embed_dim=16, n_groups=4)
    model = DiffusionModel(config)
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    checkpoint = Checkpoint(config, Normalizer.from_stats(demos.stats()), state, 'base-v1')
    return checkpoint.save(tmp_path / 'base.ckpt')


def _finetuner(data_root: DataRoot, base: Path, published: list[Checkpoint],
               **config: object) -> OnlineFinetuner:
    settings = {'batch_size': 8, 'sync_every': 3, 'rescan_s': 30.0, **config}
    return OnlineFinetuner(data_root.root, base, data_root.root / 'trainer',
                           OnlineConfig(**settings), published.append)  # type: ignore[arg-type]


def test_batches_draw_half_from_corrections_and_half_from_demos(
        data_root: DataRoot, base_checkpoint: Path) -> None:
    _record(data_root, 'fix_1', 'correction', 30, 20)
    finetuner = _finetuner(data_root, base_checkpoint, [])
    assert finetuner.ingest() == 3
    batch, owners = finetuner.batches.batch()
    assert batch['action'].shape == (8, 16, 10)
    assert owners == {'fix_1': 4}
    assert finetuner.status.demos == 2 and finetuner.status.corrections == 1


def test_online_fraction_sets_the_share_of_corrections(
        data_root: DataRoot, base_checkpoint: Path) -> None:
    _record(data_root, 'fix_1', 'correction', 30, 20)
    finetuner = _finetuner(data_root, base_checkpoint, [], online_fraction=0.25)
    finetuner.ingest()
    _, owners = finetuner.batches.batch()
    assert owners == {'fix_1': 2}


def test_incomplete_corrections_are_never_trained_on(
        data_root: DataRoot, base_checkpoint: Path) -> None:
    _record(data_root, 'fix_lost', 'correction', 30, 20, status='incomplete')
    finetuner = _finetuner(data_root, base_checkpoint, [])
    finetuner.ingest()
    assert finetuner.status.corrections == 0
    assert 'fix_lost' not in finetuner.corrections.episode_ids


def test_a_correction_without_samples_does_not_block_the_ones_after_it(
        data_root: DataRoot, base_checkpoint: Path) -> None:
    _record(data_root, 'fix_short', 'correction', 2, 20)     # too short for one window
    _record(data_root, 'fix_1', 'correction', 30, 30)
    finetuner = _finetuner(data_root, base_checkpoint, [])
    assert finetuner.ingest() == 4                              # 2 demos, 2 corrections
    assert finetuner.corrections.episode_ids == ['fix_short', 'fix_1']
    _, owners = finetuner.batches.batch()
    assert owners == {'fix_1': 4}
    assert finetuner.ingest() == 0


def test_publishes_every_sync_every_steps_with_the_step_in_the_version(
        data_root: DataRoot, base_checkpoint: Path) -> None:
    _record(data_root, 'fix_1', 'correction', 30, 20)
    published: list[Checkpoint] = []
    finetuner = _finetuner(data_root, base_checkpoint, published)
    finetuner.ingest()
    for _ in range(7):
        finetuner.train_step()
    assert [c.version.rsplit('-s', 1)[1] for c in published] == ['3', '6']
    assert finetuner.status.drawn['fix_1'] == 7 * 4


def test_a_new_correction_is_published_after_sync_after_new_steps_on_it(
        data_root: DataRoot, base_checkpoint: Path) -> None:
    _record(data_root, 'fix_1', 'correction', 30, 20)
    published: list[Checkpoint] = []
    finetuner = _finetuner(data_root, base_checkpoint, published, sync_every=50,
                           sync_after_new=4)
    finetuner.ingest()                                    # picked up at step 0
    for _ in range(6):
        finetuner.train_step()
    _record(data_root, 'fix_2', 'correction', 30, 30)
    finetuner.ingest()                                    # picked up at step 6
    for _ in range(44):
        finetuner.train_step()
    steps = [int(c.version.rsplit('-s', 1)[1]) for c in published]
    assert steps == [4, 10, 50]                           # then the sync_every cadence
    assert finetuner.status.picked_up == {'fix_1': 0, 'fix_2': 6}


def test_restart_resumes_from_the_last_published_model_and_step(
        data_root: DataRoot, base_checkpoint: Path) -> None:
    _record(data_root, 'fix_1', 'correction', 30, 20)
    published: list[Checkpoint] = []
    first = _finetuner(data_root, base_checkpoint, published)
    first.ingest()
    for _ in range(4):
        first.train_step()
    last = published[-1]
    second = _finetuner(data_root, base_checkpoint, [])
    assert second.trainer.step_count == 3
    assert second.model.version == last.version
    for key, value in last.state_dict.items():
        assert np.array_equal(second.model.state_dict[key].numpy(), value.numpy()), key


def test_idles_without_corrections_then_trains_when_one_is_announced(
        data_root: DataRoot, base_checkpoint: Path) -> None:
    published: list[Checkpoint] = []
    finetuner = _finetuner(data_root, base_checkpoint, published)
    stop = threading.Event()
    thread = threading.Thread(target=finetuner.run, args=(stop,))
    thread.start()
    try:
        time.sleep(0.5)
        assert finetuner.status.state == 'waiting_for_corrections'
        assert finetuner.status.step == 0
        assert finetuner.status.scans == 1, 'an idle trainer must not poll the dataset'
        assert [c.version for c in published] == ['base-v1']
        _record(data_root, 'fix_1', 'correction', 30, 20)
        finetuner.notify('fix_1')
        deadline = time.monotonic() + 30
        while len(published) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(published) >= 2
        assert finetuner.status.drawn.get('fix_1', 0) > 0
        assert list(finetuner.status.pickup_s) == ['fix_1']    # timed once, at its first batch
        assert 0 < finetuner.status.pickup_s['fix_1'] < 30
    finally:
        stop.set()
        finetuner.wake()
        thread.join(timeout=30)
    assert not thread.is_alive()


def test_stops_at_max_steps_after_publishing_the_last_model(
        data_root: DataRoot, base_checkpoint: Path) -> None:
    _record(data_root, 'fix_1', 'correction', 30, 20)
    published: list[Checkpoint] = []
    finetuner = _finetuner(data_root, base_checkpoint, published, max_steps=4, rescan_s=0.2)
    stop = threading.Event()
    thread = threading.Thread(target=finetuner.run, args=(stop,))
    thread.start()
    try:
        deadline = time.monotonic() + 30
        while finetuner.status.state != 'finished' and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
    finally:
        stop.set()
        finetuner.wake()
        thread.join(timeout=30)
    assert finetuner.status.state == 'stopped'
    assert finetuner.trainer.step_count == 4
    assert [c.version.rsplit('-s', 1)[-1] for c in published[1:]] == ['3', '4']


def test_an_episode_that_cannot_be_trained_on_is_refused_once_not_at_every_rescan(
        tmp_path: Path, data_root: DataRoot, caplog: pytest.LogCaptureFixture) -> None:
    spec = ObservationSpec(image_size=None, tcp_pose=True, gripper=True, extras=('force',))
    config = PolicyConfig(observation=spec, extras_dims={'force': 3}, down_dims=(16, 32),
                          step_embed_dim=16, n_groups=4)
    normalizer = Normalizer.fit(-np.ones(10), np.ones(10), np.zeros(13), np.ones(13))
    base = Checkpoint(config, normalizer, dict(DiffusionModel(config).state_dict()),
                      'needs-force').save(tmp_path / 'force.ckpt')
    finetuner = _finetuner(data_root, base, [])
    with caplog.at_level('ERROR', logger='robopocket_ros.training.online'):
        assert finetuner.ingest() == 0
        assert finetuner.ingest() == 0
    refused = [r.getMessage() for r in caplog.records]
    assert len(refused) == 2                     # demo_a and demo_b, each reported once
    assert all(m.endswith("frame 0 lacks extras 'force'") for m in refused), refused
