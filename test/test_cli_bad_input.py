"""Every bad input a new user met, as a subprocess of ``robopocket``: exit 2, one line on
stderr, no traceback; and ``robopocket train`` on what a data root holds (no config, or
docs/policy.md's recipe as it stands there)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from dataset_helpers import line_episode, make_meta, write_episode

from robopocket_ros.dataset import DataRoot
from robopocket_ros.demo.phases import synthesise_demos
from robopocket_ros.demo.plan import DemoPlan

CLI = [sys.executable, '-c', 'from robopocket_ros.cli import main; main()']
DOCS = Path(__file__).resolve().parent.parent / 'docs'


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300, check=False)


def _assert_bad_input(proc: subprocess.CompletedProcess[str], *needles: str) -> str:
    err = proc.stderr
    assert proc.returncode == 2, (proc.returncode, err)
    assert 'Traceback' not in err, err
    assert len(err.strip().splitlines()) == 1, err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


@pytest.fixture(scope='module')
def mixed_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A data root of two episodes without camera images and one with."""
    path = tmp_path_factory.mktemp('mixed')
    root = DataRoot(path)
    root.acquire()
    try:
        for i, images in enumerate((False, False, True)):
            start = 10**18 + i * 10**10
            write_episode(root, make_meta(f'take-{i}', start_ns=start),
                          line_episode('pocket_left', start, 40, images=images))
    finally:
        root.release()
    return path


@pytest.fixture(scope='module')
def state_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three synthesised expert demos with the simulation's sim_state extras."""
    path = tmp_path_factory.mktemp('state')
    synthesise_demos(path, range(3), DemoPlan.quick(obs='state'), 'base')
    return path


def _copy_root(source: Path, dest: Path) -> Path:
    import shutil
    shutil.copytree(source, dest)
    return dest


@pytest.mark.parametrize('content', [b'\xff\xfe not utf-8\n', b'not json at all\n'])
def test_a_damaged_index_names_the_command_that_rebuilds_it(
        mixed_root: Path, tmp_path: Path, content: bytes) -> None:
    root = _copy_root(mixed_root, tmp_path / 'root')
    (root / 'index.jsonl').write_bytes(content)
    for args in (('episodes', '--data-root', str(root)),
                 ('train', str(root), '--out', str(tmp_path / 'x.ckpt'), '--no-progress'),
                 ('export', 'umi', str(root), str(tmp_path / 'x.zarr.zip'))):
        _assert_bad_input(_run(*args, cwd=tmp_path), 'index.jsonl',
                          'robopocket episodes rebuild-index')
    done = _run('episodes', 'rebuild-index', '--data-root', str(root), cwd=tmp_path)
    assert done.returncode == 0 and 'indexed 3 episode(s)' in done.stdout


def test_a_bag_without_rosbag2_metadata_is_named_once_and_skipped(
        mixed_root: Path, tmp_path: Path) -> None:
    root = _copy_root(mixed_root, tmp_path / 'root')
    meta = root / 'episodes' / 'take-0' / 'metadata.yaml'
    meta.write_text(meta.read_text().replace('rosbag2_bagfile_information', 'other'))
    (root / 'index.jsonl').unlink()
    proc = _run('episodes', 'rebuild-index', '--data-root', str(root), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if 'take-0' in line]
    assert len(lines) == 1, proc.stderr
    assert 'has no rosbag2_bagfile_information mapping' in lines[0]
    assert 'indexed 2 episode(s)' in proc.stdout


def test_bad_arguments_and_files_of_each_command(mixed_root: Path, tmp_path: Path) -> None:
    a_file = tmp_path / 'a_file'
    a_file.write_text('x')
    busy = tmp_path / 'busy'
    busy.mkdir()
    (busy / 'something').write_text('x')
    no_token = tmp_path / 'no_token.yaml'
    no_token.write_text(yaml.safe_dump({'phone_bridge': {'ros__parameters': {
        'bridge': {'port': 9000}}}}))
    not_params = tmp_path / 'not_params.yaml'
    not_params.write_text('bridge: {}\n')
    bad_key = tmp_path / 'bad_key.yaml'
    bad_key.write_text('policy: {no_such_key: 1}\n')
    root = str(mixed_root)
    cases: list[tuple[tuple[str, ...], str]] = [
        (('cert', '--host', '', '--out', str(tmp_path / 'c')), 'neither an IP address'),
        (('cert', '--host', 'lab', '--out', '/proc/robopocket'), 'cannot write'),
        (('pair', '--params', str(no_token)), 'sets no bridge.token'),
        (('pair', '--params', str(not_params)), 'is not a ROS parameter file'),
        (('export', 'lerobot', root, root), 'exists'),
        (('export', 'lerobot', root, str(tmp_path / 'o'), '--fps', '7.5'), 'whole number'),
        (('export', 'lerobot', root, str(tmp_path / 'o'), '--fps', '1000'), '1 … 30'),
        (('export', 'umi', root, str(tmp_path / 'o'), '--image-size', '0'), '1 … 2048'),
        (('demo', '--quick', '--out', str(a_file)), 'not a directory'),
        (('study', '--quick', '--out', str(busy)), 'holds no plan.json'),
        (('study', '--quick', '--out', str(a_file)), 'not a directory'),
        (('eval', '--checkpoint', str(tmp_path / 'none.ckpt')), 'cannot load'),
        (('train', str(tmp_path / 'none'), '--out', 'x.ckpt'), 'does not exist'),
        (('train', root, '--out', 'x.ckpt', '--config', str(bad_key)), 'no_such_key'),
        (('train', root, '--out', 'x.ckpt', '--steps', '0'), '--steps'),
        (('train', root, '--out', 'x.ckpt', '--kind', 'teleop'), 'invalid choice'),
        (('episodes', '--status', 'done'), 'invalid choice'),
        (('nonsense',), 'invalid choice'),
        (('up', '--tls-cert', str(a_file)), '--tls-cert and --tls-key go together'),
        (('up', '--params-file', str(a_file)), 'is not a folder'),
        (('up', '--nodes', 'everything'), 'invalid choice'),
    ]
    for args, needle in cases:
        err = _assert_bad_input(_run(*args, cwd=tmp_path), needle)
        assert err.startswith('robopocket'), err


def test_train_refuses_episodes_with_and_without_images_naming_them(
        mixed_root: Path, tmp_path: Path) -> None:
    err = _assert_bad_input(_run('train', str(mixed_root), '--out', 'x.ckpt', '--no-progress',
                                 cwd=tmp_path), 'take-2', 'take-0', '--kind')
    assert '1 carry camera images' in err and '2 do not' in err
    _assert_bad_input(_run('train', str(mixed_root), '--out', 'x.ckpt', '--no-progress',
                           '--tag', 'none', cwd=tmp_path), 'no finished episodes')


def test_an_image_policy_on_episodes_without_images_says_why_there_are_no_samples(
        state_root: Path, tmp_path: Path) -> None:
    image = tmp_path / 'image.yaml'
    image.write_text('policy:\n  observation: {image_size: 32}\n')
    _assert_bad_input(_run('train', str(state_root), '--out', 'x.ckpt', '--no-progress',
                           '--config', str(image), cwd=tmp_path), 'had no camera image')


def test_train_without_a_config_observes_what_the_episodes_carry(
        state_root: Path, tmp_path: Path) -> None:
    proc = _run('train', str(state_root), '--out', str(tmp_path / 'x.ckpt'), '--steps', '2',
                '--no-progress', cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert ('observation from the data: TCP pose, gripper, extras sim_state (no camera '
            'images in the 3 episodes)') in proc.stderr
    from robopocket_ros.policy.checkpoint import Checkpoint
    config = Checkpoint.load(tmp_path / 'x.ckpt').config
    assert config.observation.image_size is None
    assert config.observation.extras == ('sim_state',)
    assert config.extras_dims['sim_state'] > 0


def _recipe() -> str:
    text = (DOCS / 'policy.md').read_text('utf8')
    match = re.search(r'```yaml\n(# recipe: state policy\n.*?)```', text, re.S)
    assert match, 'docs/policy.md lost its state-policy recipe'
    return match.group(1)


def test_the_state_policy_recipe_of_the_docs_trains_on_synthesised_demos(
        state_root: Path, tmp_path: Path) -> None:
    config = tmp_path / 'recipe.yaml'
    config.write_text(_recipe())
    proc = _run('train', str(state_root), '--out', str(tmp_path / 'x.ckpt'), '--steps', '2',
                '--config', str(config), '--no-progress', cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    wrong = tmp_path / 'wrong.yaml'
    wrong.write_text(_recipe().replace('prediction_type: sample',
                                       'prediction_type: sample\n  extras_dims: {sim_state: 3}'))
    _assert_bad_input(_run('train', str(state_root), '--out', str(tmp_path / 'y.ckpt'),
                           '--steps', '2', '--config', str(wrong), '--no-progress',
                           cwd=tmp_path), 'extras_dims differ from the data', 'sim_state 3')
