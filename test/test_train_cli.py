"""``robopocket train``: real episode bags in, checkpoint + loss curve out, resume."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml
from dataset_helpers import line_episode, make_meta, write_episode

from robopocket_ros.cli import main
from robopocket_ros.dataset import DataRoot
from robopocket_ros.policy import Checkpoint

TINY = {
    'policy': {
        'observation': {'image_size': 32, 'tcp_pose': True, 'gripper': True},
        'encoder': {'widths': [8, 16], 'blocks': [1, 1], 'groups': 4},
        'down_dims': [16, 32], 'step_embed_dim': 16, 'n_groups': 4,
    },
    'train': {'batch_size': 8, 'checkpoint_every': 2, 'warmup_steps': 0},
}


@pytest.fixture(autouse=True)
def _threads() -> None:
    torch.set_num_threads(1)


@pytest.fixture
def data_root(tmp_path: Path) -> Path:
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    try:
        for i in range(2):
            start = 10**18 + i * 10**10
            write_episode(root, make_meta(f'ep{i}', start_ns=start),
                          line_episode('pocket_left', start, 40))
    finally:
        root.release()
    return root.root


@pytest.fixture
def config(tmp_path: Path) -> Path:
    path = tmp_path / 'tiny.yaml'
    path.write_text(yaml.safe_dump(TINY))
    return path


def _train(*args: str) -> int:
    with pytest.raises(SystemExit) as exit_info:
        main(['train', *args, '--no-progress', '--device', 'cpu'])
    return int(exit_info.value.code or 0)


def test_train_writes_a_checkpoint_and_loss_curve_and_resumes_from_it(
        data_root: Path, config: Path, tmp_path: Path) -> None:
    out = tmp_path / 'models' / 'policy.ckpt'
    assert _train(str(data_root), '--out', str(out), '--steps', '4', '--config',
                  str(config)) == 0
    ckpt = Checkpoint.load(out)
    assert ckpt.version.startswith('offline-') and ckpt.version.endswith('-s4')
    assert ckpt.training is not None and ckpt.training['step'] == 4
    assert ckpt.config.observation.image_size == 32
    assert ckpt.config.down_dims == (16, 32)
    assert ckpt.normalizer.low_dim_size == 10
    png = out.with_name('policy.loss.png')
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert _train(str(data_root), '--out', str(out), '--steps', '6', '--config', str(config),
                  '--resume') == 0
    again = Checkpoint.load(out)
    assert again.training is not None and again.training['step'] == 6
    assert len(again.training['losses']) == 6
    assert again.training['losses'][:4] == ckpt.training['losses']


def test_train_on_an_empty_data_root_fails_with_a_clear_message(
        tmp_path: Path, config: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / 'empty').mkdir()
    code = _train(str(tmp_path / 'empty'), '--out', str(tmp_path / 'x.ckpt'), '--config',
                  str(config))
    assert code == 2
    assert 'no finished episodes under' in capsys.readouterr().err
    assert not (tmp_path / 'x.ckpt').exists()


def test_an_unknown_config_key_is_reported_with_the_known_ones(
        data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump({'train': {'learning_rate': 1e-3}}))
    code = _train(str(data_root), '--out', str(tmp_path / 'x.ckpt'), '--config', str(bad))
    assert code == 2
    assert "unknown train config keys ['learning_rate']" in capsys.readouterr().err


def test_train_with_held_out_episodes_scores_them_and_keeps_the_curve(
        data_root: Path, config: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    held = DataRoot(tmp_path / 'held_out')
    held.acquire()
    try:
        start = 2 * 10**18
        write_episode(held, make_meta('val0', start_ns=start), line_episode('pocket_left',
                                                                             start, 40))
    finally:
        held.release()
    doc = yaml.safe_load(config.read_text())
    doc['train'].update(validate_every=2, patience=0)
    config.write_text(yaml.safe_dump(doc))
    out = tmp_path / 'policy.ckpt'
    assert _train(str(data_root), '--out', str(out), '--steps', '6', '--config', str(config),
                  '--validation', str(held.root)) == 0
    assert 'held-out validation loss' in capsys.readouterr().out
    training = Checkpoint.load(out).training
    assert training is not None
    assert [step for step, _ in training['validation']] == [2, 4, 6]
    assert _train(str(data_root), '--out', str(tmp_path / 'x.ckpt'), '--steps', '2',
                  '--config', str(config), '--validation', str(tmp_path / 'nowhere')) == 2
