"""Episode labels (outcome, tags): from the phone's stop through the bridge and the writer
into the bag and the index; edited afterwards with ``robopocket episodes label / delete /
restore`` (beside a running writer, and across a crash between any two steps); the filters
of DataRoot.episodes, ``robopocket train`` and the online trainer."""

from __future__ import annotations

import asyncio
import json
import logging
import shutil
from pathlib import Path
from typing import Any

import pytest
import yaml
from bridge_rig import JPEG, phone, running_bridge
from conftest import free_port, wait_until
from dataset_helpers import (
    assert_index_rebuilds_identically,
    line_episode,
    make_meta,
    write_episode,
)
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rosbags.rosbag2 import Reader
from test_train_cli import TINY
from writer_rig import writer_node

from robopocket_ros.cli import main
from robopocket_ros.dataset import DataRoot
from robopocket_ros.dataset.catalogue.index import parse_index, read_bag_meta
from robopocket_ros.dataset.catalogue.labels import Edit, edit_steps, finish_pending
from robopocket_ros.dataset.reading.samples import SampleDataset
from robopocket_ros.domain.errors import EventError
from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.policy import DiffusionModel, Normalizer, PolicyConfig
from robopocket_ros.policy.checkpoint import Checkpoint
from robopocket_ros.protocol import errors as codes
from robopocket_ros.training.errors import TrainingError
from robopocket_ros.training.online import OnlineConfig, OnlineFinetuner
from robopocket_ros.wire import topics

DEV = 'pocket_left'
T0 = 10**18
SECOND = 10**9


def _cli(*argv: str) -> int:
    with pytest.raises(SystemExit) as exit_info:
        main(list(argv))
    return int(exit_info.value.code or 0)


def _custom(bag: Path) -> dict[str, Any]:
    doc = yaml.safe_load((bag / 'metadata.yaml').read_text())
    custom: dict[str, Any] = doc['rosbag2_bagfile_information']['custom_data']
    return custom


def _labels(data: Path) -> dict[str, tuple[str | None, tuple[str, ...]]]:
    return {m.episode_id: (m.outcome, m.tags) for m in DataRoot(data).load_index()}


# -- from the phone -------------------------------------------------------------------------

def test_labels_of_a_stop_reach_bag_and_index_and_edits_work_beside_the_writer(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data = tmp_path / 'data'
    port = free_port()
    writer = writer_node(ros_context, data)
    executor.add_node(writer)
    root = DataRoot(data)

    def saved(count: int) -> None:
        wait_until(lambda: len(root.load_index()) == count, 15, f'{count} episode(s) indexed')

    try:
        with running_bridge(ros_context, executor, port):
            async def take(p: Any, **labels: Any) -> str:
                episode = await p.start_episode(task='sort')
                await asyncio.wait_for(p.episode_ack.get(), 10)
                for i in range(4):
                    await p.send_frame((0.01 * i, 0, 0, 0, 0, 0, 1), gripper_width=0.01,
                                       image=JPEG)
                    await asyncio.sleep(0.01)
                await p.stop_episode(episode, **labels)
                ack = await asyncio.wait_for(p.episode_ack.get(), 10)
                assert (ack.action, ack.status) == ('stop', 'saved')
                return str(episode)

            async def go() -> list[str]:
                p = phone(port, device=DEV, user='ana')
                await p.connect()
                await asyncio.to_thread(wait_until, lambda: writer.ready_for(
                    DEV, (topics.EPISODE, topics.TCP_POSE, topics.GRIPPER, topics.IMAGE)),
                    20.0, 'writer subscribed')
                first = await take(p, outcome='success', tags=['clean', 'cup:red'])
                await asyncio.to_thread(saved, 1)
                # an edit while the writer holds the root's lock, then the writer saves more
                ids = [m.episode_id for m in root.load_index()]
                assert await asyncio.to_thread(_cli, 'episodes', 'label', ids[0], '--tag',
                                               'checked', '--data-root', str(data)) == 0
                second = await take(p)                              # an old-style stop
                await asyncio.to_thread(saved, 2)
                # a bad label is refused; the session and the take live on
                episode = await p.start_episode(task='sort')
                await asyncio.wait_for(p.episode_ack.get(), 10)
                await p.send_frame((0, 0, 0, 0, 0, 0, 1), gripper_width=0.01, image=JPEG)
                await p.stop_episode(episode, tags=['no spaces'])
                error = await asyncio.wait_for(p.errors.get(), 10)
                assert error.code == codes.MALFORMED and 'episode.tags' in error.message
                await p.stop_episode(episode, outcome='failure')
                await asyncio.wait_for(p.episode_ack.get(), 10)
                await asyncio.to_thread(saved, 3)
                assert await asyncio.to_thread(_cli, 'episodes', 'delete', ids[0],
                                               '--data-root', str(data)) == 0
                await take(p, outcome='failure')
                await asyncio.to_thread(saved, 3)
                await p.close()
                return [first, second, str(episode)]

            clients = asyncio.run(go())
    finally:
        writer.destroy_node()
    metas = root.load_index()
    assert [m.client_episode for m in metas[:2]] == clients[1:]
    assert [(m.outcome, m.tags) for m in metas] == [(None, ()), ('failure', ()),
                                                    ('failure', ())]
    assert root.index_path.read_text().count('\n') == 3
    (trashed,) = (data / 'trash').iterdir()
    assert (read_bag_meta(trashed).outcome, read_bag_meta(trashed).tags) == (
        'success', ('clean', 'cup:red', 'checked'))
    assert _custom(trashed)['robopocket.tags'] == '["clean", "cup:red", "checked"]'
    assert 'robopocket.outcome' not in _custom(data / 'episodes' / metas[0].episode_id)
    assert_index_rebuilds_identically(data)


@pytest.mark.parametrize('changes', [{'outcome': 'meh'}, {'tags': 'x'}, {'tags': ['a b']},
                                     {'tags': [str(i) for i in range(17)]}])
def test_an_event_with_bad_labels_is_refused(changes: dict[str, Any]) -> None:
    good = EpisodeEvent('stop', 'e1', DEV, 5, outcome='success', tags=('a', 'b'))
    assert EpisodeEvent.from_json(good.to_json()) == good
    with pytest.raises(EventError):
        EpisodeEvent.from_json(json.dumps({**json.loads(good.to_json()), **changes}))


# -- after the fact -------------------------------------------------------------------------

@pytest.fixture
def data(tmp_path: Path) -> Path:
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    try:
        write_episode(root, make_meta('a', start_ns=T0, outcome='failure', tags=('slip', 'x')),
                      line_episode(DEV, T0, 3, images=False))
        write_episode(root, make_meta('b', start_ns=T0 + SECOND, task='pour'),
                      line_episode(DEV, T0 + SECOND, 3, images=False))
    finally:
        root.release()
    return root.root


def test_label_delete_restore_round_trip_through_the_cli(
        data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = yaml.safe_load((data / 'episodes/a/metadata.yaml').read_text())
    root = ('--data-root', str(data))
    assert _cli('episodes', 'label', 'a', '--outcome', 'success', '--tag', 'good',
                '--untag', 'slip', *root) == 0
    assert capsys.readouterr().out == 'a: outcome success, tags x,good\n'
    after = yaml.safe_load((data / 'episodes/a/metadata.yaml').read_text())
    info, old = after['rosbag2_bagfile_information'], before['rosbag2_bagfile_information']
    assert {k: v for k, v in info.items() if k != 'custom_data'} == {
        k: v for k, v in old.items() if k != 'custom_data'}
    changed = {k for k in info['custom_data'] if info['custom_data'][k] !=
               old['custom_data'].get(k)}
    assert changed == {'robopocket.outcome', 'robopocket.tags'}
    with Reader(data / 'episodes' / 'a') as reader:               # rosbag2 still opens it
        assert reader.message_count == old['message_count']
    assert _labels(data) == {'a': ('success', ('x', 'good')), 'b': (None, ())}

    assert _cli('episodes', '--outcome', 'success', '--tag', 'good', '--json', *root) == 0
    assert [line.count('"episode_id": "a"') for line in
            capsys.readouterr().out.splitlines()] == [1]
    assert _cli('episodes', '--outcome', 'none', *root) == 0
    listing = capsys.readouterr().out.splitlines()
    assert listing[0].startswith('b ') and listing[0].endswith('  -  -')
    assert listing[1] == f'1 episode(s) in {data}'

    assert _cli('episodes', 'label', 'a', '--outcome', 'none', '--untag', 'x', '--untag',
                'good', *root) == 0
    assert 'robopocket.outcome' not in _custom(data / 'episodes' / 'a')
    assert _cli('episodes', 'label', 'a', '--tag', 'kept', '--outcome', 'failure', *root) == 0
    assert _cli('episodes', 'delete', 'a', *root) == 0
    assert DataRoot(data).episodes() == DataRoot(data).episodes(task='pour')
    assert [m.episode_id for m in parse_index(data / 'index.jsonl')] == ['b']
    capsys.readouterr()
    assert _cli('episodes', 'trash', *root) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith('a ') and out[0].endswith('  failure  kept')
    assert _cli('episodes', 'restore', 'a', *root) == 0
    assert _labels(data) == {'a': ('failure', ('kept',)), 'b': (None, ())}
    assert not (data / 'trash' / 'a').exists()
    assert_index_rebuilds_identically(data)


def test_edit_errors_are_one_line_and_change_nothing(
        data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = ('--data-root', str(data))
    index = (data / 'index.jsonl').read_text()
    capsys.readouterr()
    for argv, code, message in [
        (('label', 'nope', '--tag', 't'), 2, f"no episode 'nope' in {data / 'episodes'}"),
        (('restore', 'a'), 2, f"no episode 'a' in {data / 'trash'}"),
        (('label', 'a', '--tag', 'bad tag'), 2, "tag 'bad tag' must be"),
        (('label', 'a', *[x for i in range(16) for x in ('--tag', f't{i}')]), 2,
         '18 tags, at most 16 allowed'),
        (('delete',), 2, 'episodes delete needs an episode ID'),
    ]:
        assert _cli('episodes', *argv, *root) == code
        err = capsys.readouterr().err
        assert err.startswith('robopocket episodes: ') and message in err
        assert err.count('\n') == 1
    assert (data / 'index.jsonl').read_text() == index
    writer = DataRoot(data)
    writer.acquire()
    try:
        recording = writer.begin(make_meta('c', start_ns=T0 + 5 * SECOND))
        assert _cli('episodes', 'delete', 'c', *root) == 1
        assert 'still being recorded' in capsys.readouterr().err
        recording.abort()
    finally:
        writer.release()
    assert _cli('episodes', 'delete', 'a', *root) == 0
    assert _cli('episodes', 'label', 'a', '--tag', 't', *root) == 2
    assert 'in the trash: restore it first' in capsys.readouterr().err
    shutil.copytree(data / 'trash' / 'a', data / 'episodes' / 'a')   # recorded again, say
    assert _cli('episodes', 'restore', 'a', *root) == 1
    assert "an episode 'a' exists" in capsys.readouterr().err
    assert (data / 'trash' / 'a').is_dir()


# -- crashes between steps ------------------------------------------------------------------

EDITS = [Edit('label', 'a', 'success', ('x', 'new')), Edit('delete', 'a'),
         Edit('restore', 'a')]


def _assert_reads_correctly(data: Path) -> None:
    """Readers never see a label in the index the bag lacks, nor a trashed episode."""
    root = DataRoot(data)
    assert root.load_index() == root.scan_bags()
    if root.index_path.is_file():
        for entry in parse_index(root.index_path):
            assert not (root.trash_dir / entry.episode_id).exists()
            bag = root.episodes_dir / entry.episode_id
            if bag.is_dir():
                truth = read_bag_meta(bag)
                assert entry.outcome in (None, truth.outcome)
                assert set(entry.tags) <= set(truth.tags)


@pytest.mark.parametrize('edit', EDITS, ids=lambda e: e.action)
def test_a_crash_between_any_two_steps_reads_correctly_and_is_finished_next_time(
        edit: Edit, tmp_path: Path) -> None:
    template = DataRoot(tmp_path / 'template')
    template.acquire()
    write_episode(template, make_meta('a', start_ns=T0, outcome='failure', tags=('slip', 'x')),
                  line_episode(DEV, T0, 3, images=False))
    write_episode(template, make_meta('b', start_ns=T0 + SECOND),
                  line_episode(DEV, T0 + SECOND, 3, images=False))
    template.release()
    if edit.action == 'restore':
        assert _cli('episodes', 'delete', 'a', '--data-root', str(template.root)) == 0
    done = DataRoot(tmp_path / 'done')
    _copy(template.root, done.root)
    with done.index.lock:
        names = list(edit_steps(done, edit))
    assert names[0] == 'intent' and names[-1] == 'done' and len(names) >= 4
    expected = done.index_path.read_text()
    for k in range(1, len(names)):
        crashed = DataRoot(tmp_path / f'crash_{k}')
        _copy(template.root, crashed.root)
        steps = edit_steps(crashed, edit)
        with crashed.index.lock:
            for _ in range(k):
                next(steps)
        steps.close()                                          # the process died here
        assert crashed.index.edit_path.exists()
        _assert_reads_correctly(crashed.root)
        if k % 2:
            crashed.acquire()                                  # the writer's next start
            crashed.release()
        else:                                                  # the next edit
            assert _cli('episodes', 'label', 'b', '--tag', 'later', '--data-root',
                        str(crashed.root)) == 0
            assert _cli('episodes', 'label', 'b', '--untag', 'later', '--data-root',
                        str(crashed.root)) == 0
        assert not crashed.index.edit_path.exists()
        assert crashed.index_path.read_text() == expected
        assert sorted(p.name for p in (crashed.root / 'trash').glob('*')) == sorted(
            p.name for p in (done.root / 'trash').glob('*'))
        _assert_reads_correctly(crashed.root)
        assert_index_rebuilds_identically(crashed.root)
    assert finish_pending(done) is None


def _copy(source: Path, target: Path) -> None:
    shutil.copytree(source, target, ignore=shutil.ignore_patterns('.writer.lock',
                                                                  '.index.lock'))


# -- filters --------------------------------------------------------------------------------

def _labelled_root(path: Path, frames: int = 40, images: bool = True) -> DataRoot:
    root = DataRoot(path)
    root.acquire()
    labels: list[dict[str, Any]] = [{'outcome': 'success', 'tags': ('cup', 'left')},
                                    {'outcome': 'success', 'tags': ('cup',)},
                                    {'outcome': 'failure', 'tags': ('cup', 'left')}, {}]
    for i, label in enumerate(labels):
        start = T0 + i * 10 * SECOND
        write_episode(root, make_meta(f'ep{i}', start_ns=start, kind='correction', **label),
                      line_episode(DEV, start, frames, images=images))
    root.release()
    return root


def test_data_root_filters_by_outcome_and_all_tags(tmp_path: Path) -> None:
    root = _labelled_root(tmp_path / 'data', frames=2, images=False)

    def ids(**filters: Any) -> list[str]:
        return [r.meta.episode_id for r in root.episodes(**filters)]

    assert ids(outcome='success') == ['ep0', 'ep1']
    assert ids(outcome='none') == ['ep3']
    assert ids(tags=['cup', 'left']) == ['ep0', 'ep2']
    assert ids(outcome='success', tags=['left']) == ['ep0']
    assert ids(tags=['nope']) == []
    assert ids() == ['ep0', 'ep1', 'ep2', 'ep3']


def test_robopocket_train_takes_only_the_filtered_episodes(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    import torch
    torch.set_num_threads(1)
    root = _labelled_root(tmp_path / 'data')
    config = tmp_path / 'tiny.yaml'
    config.write_text(yaml.safe_dump(TINY))
    base = ('train', str(root.root), '--out', str(tmp_path / 'p.ckpt'), '--config',
            str(config), '--steps', '2', '--no-progress', '--device', 'cpu')
    with caplog.at_level(logging.INFO):
        assert _cli(*base, '--outcome', 'success', '--tag', 'left') == 0
    assert any('from 1 episodes' in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.INFO):
        assert _cli(*base, '--tag', 'cup') == 0
    assert any('from 3 episodes' in r.getMessage() for r in caplog.records)
    assert _cli(*base, '--outcome', 'failure', '--tag', 'cup', '--tag', 'right') == 2


def test_the_online_trainer_takes_only_the_filtered_episodes(tmp_path: Path) -> None:
    root = _labelled_root(tmp_path / 'data', images=False)
    spec = ObservationSpec(image_size=None, tcp_pose=True, gripper=True)
    config = PolicyConfig(observation=spec, down_dims=(16, 32), step_embed_dim=16, n_groups=4)
    state = {k: v.detach().clone() for k, v in DiffusionModel(config).state_dict().items()}
    stats = SampleDataset(root.episodes(), spec).stats()
    base = Checkpoint(config, Normalizer.from_stats(stats), state, 'base-v1').save(
        tmp_path / 'base.ckpt')
    finetuner = OnlineFinetuner(root.root, base, tmp_path / 'trainer', OnlineConfig(
        batch_size=8, outcome='success', tags=('cup',)), lambda _: None)
    assert finetuner.ingest() == 2
    assert finetuner.corrections.episode_ids == ['ep0', 'ep1']
    assert _cli('episodes', 'label', 'ep3', '--outcome', 'success', '--tag', 'cup',
                '--data-root', str(root.root)) == 0
    assert finetuner.ingest() == 1                 # labelled later: picked up at the rescan
    with pytest.raises(TrainingError, match='outcome'):
        OnlineConfig(outcome='great')
