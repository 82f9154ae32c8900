"""``robopocket``'s errors: on stderr, exit 2 for bad input and 1 for a failure while running;
option choices are the core's Literals."""

from __future__ import annotations

from pathlib import Path
from typing import get_args

import pytest

from robopocket_ros.cli import main
from robopocket_ros.dataset import DataRoot
from robopocket_ros.dataset.meta import EpisodeStatus
from robopocket_ros.domain.events import EpisodeKind
from robopocket_ros.policy import Device


def _exit_code(*argv: str) -> int:
    with pytest.raises(SystemExit) as exit_info:
        main(list(argv))
    return int(exit_info.value.code or 0)


def test_eval_of_a_missing_checkpoint_is_bad_input_named_on_stderr(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / 'nope.ckpt'
    assert _exit_code('eval', '--checkpoint', str(missing)) == 2
    out = capsys.readouterr()
    assert out.err.startswith('robopocket eval: cannot load ') and str(missing) in out.err
    assert out.out == ''


def test_train_on_a_data_root_that_does_not_exist_is_bad_input(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / 'no_such_root'
    assert _exit_code('train', str(missing), '--out', str(tmp_path / 'x.ckpt'),
                      '--device', 'cpu', '--no-progress') == 2
    assert f'robopocket train: data root {missing} does not exist' in capsys.readouterr().err
    assert not missing.exists()


def test_episodes_of_a_data_root_that_does_not_exist_is_bad_input_and_creates_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / 'no_such_root'
    for action in ('list', 'recover'):
        assert _exit_code('episodes', action, '--data-root', str(missing)) == 2
        out = capsys.readouterr()
        assert out.err == f'robopocket episodes: data root {missing} does not exist\n'
        assert out.out == ''
    assert not missing.exists()


def test_a_busy_data_root_is_a_failure_while_running(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    writer = DataRoot(tmp_path)
    writer.acquire()
    try:
        assert _exit_code('episodes', 'recover', '--data-root', str(tmp_path)) == 1
    finally:
        writer.release()
    err = capsys.readouterr().err
    assert err.startswith('robopocket episodes: ') and 'run one dataset_writer' in err


@pytest.mark.parametrize(('argv', 'literal'), [
    (('train', 'root', '--out', 'x.ckpt', '--device', 'tpu'), Device),
    (('train', 'root', '--out', 'x.ckpt', '--kind', 'teleop'), EpisodeKind),
    (('episodes', '--status', 'done'), EpisodeStatus),
])
def test_a_value_outside_the_core_literal_is_refused_by_argparse_with_its_values(
        argv: tuple[str, ...], literal: object, capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(*argv) == 2
    err = capsys.readouterr().err
    assert 'invalid choice' in err
    assert all(repr(value) in err for value in get_args(literal))
