"""``robopocket demo --task bimanual --quick`` end to end: real node processes, simulated
rigs (two phones each), rig takes on disk, the report checked against them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from robopocket_ros.dataset import DataRoot, EpisodeReader, EpisodeRecord
from robopocket_ros.demo.bimanual_phases import evaluate_rig_checkpoint
from robopocket_ros.demo.bimanual_plan import BimanualDemoPlan
from robopocket_ros.policy import Checkpoint

PNG = b'\x89PNG\r\n\x1a\n'
CLI = [sys.executable, '-c', 'from robopocket_ros.cli import main; main()', 'demo',
       '--task', 'bimanual']
ARMS = ('base', 'instant_pi', 'demos', 'finetune_only')


pytestmark = pytest.mark.usefixtures('whole_system_alone')


@pytest.fixture(scope='module')
def quick_run(tmp_path_factory: pytest.TempPathFactory, ros_env_module: dict[str, str]
              ) -> tuple[Path, dict[str, object], dict[str, object]]:
    out = tmp_path_factory.mktemp('demo_bimanual') / 'out'
    proc = subprocess.run([*CLI, '--quick', '--no-progress', '--out', str(out)],
                          env=ros_env_module,
                          capture_output=True, text=True, timeout=540)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-6000:]
    report = json.loads((out / 'report.json').read_text(encoding='utf8'))
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    return out, report, summary


def _topics(record: EpisodeRecord) -> set[str]:
    with EpisodeReader(record) as reader:
        return set(reader.topics())


@pytest.mark.timeout(600)
def test_bimanual_quick_demo_scores_every_arm_on_the_same_layouts(quick_run: tuple) -> None:
    import torch

    out, report, summary = quick_run
    plan = BimanualDemoPlan.quick()
    assert report['task'] == summary['task'] == 'bimanual'
    for arm in ARMS:
        assert 0.0 <= report['arms'][arm]['score'] <= 1.0
        assert all(0 <= p <= 4 for p in report['arms'][arm]['points'])
        assert len(report['arms'][arm]['points']) == plan.eval_episodes
    assert summary['instant_pi_score'] == report['arms']['instant_pi']['score']
    torch.set_num_threads(plan.base_threads)
    checkpoint = Checkpoint.load(out / 'instant_pi.ckpt')     # the saved model, scored again
    assert checkpoint.config.observation.arms == ('left', 'right')
    assert checkpoint.config.action_dim == 20
    points = [s.points for s in evaluate_rig_checkpoint(checkpoint, plan).scores]
    assert points == report['arms']['instant_pi']['points']


@pytest.mark.timeout(600)
def test_bimanual_quick_demo_saves_rig_corrections_the_trainer_trained_on(
        quick_run: tuple) -> None:
    out, report, _ = quick_run
    root = DataRoot(out / 'data')
    bags = root.episodes(kind='correction')
    assert bags and report['pi']['corrections_saved'] == len(bags)
    assert report['data']['correction_bags'] == len(bags)
    assert report['pi']['corrections_unsaved'] == 0
    for bag in bags:
        rig = bag.meta.rig
        assert rig.startswith('sim_rig_') and bag.meta.devices == (f'{rig}_left', f'{rig}_right')
        assert bag.meta.device == f'{rig}_left' and bag.meta.arm == 'left'
        topics = _topics(bag)
        for device in bag.meta.devices:
            assert f'/{device}/tcp_pose' in topics and f'/{device}/gripper' in topics
    assert report['data']['rigs'] == {b.meta.rig: list(b.meta.devices) for b in bags}
    state = json.loads((out / 'data' / 'trainer' / 'online_state.json').read_text())
    trained = set(state['episodes']) & {b.meta.episode_id for b in bags}
    assert trained and report['trainer']['corrections_trained'] == len(trained)
    assert report['pi']['expert_steps'] == sum(e['expert_steps']
                                               for e in report['pi']['per_episode'])
    assert all(e['partner_acks'] == e['saved'] for e in report['pi']['per_episode'])


@pytest.mark.timeout(600)
def test_bimanual_quick_demo_streams_rig_demos_and_synthesises_the_rest(
        quick_run: tuple) -> None:
    out, report, _ = quick_run
    plan = BimanualDemoPlan.quick()
    demos = DataRoot(out / 'data').episodes(kind='demo', status='complete')
    assert all(len(d.meta.devices) == 2 and d.meta.rig for d in demos)
    streamed = [d for d in demos if d.meta.rig.startswith('sim_rig_')]
    assert len(streamed) == report['data']['streamed_demos'] == plan.streamed_demos
    assert len(demos) - len(streamed) == report['data']['synthesised_demos'] == plan.base_demos
    for entry in report['data']['streamed']:
        assert entry['status'] == entry['partner_status'] == 'saved' and entry['points'] == 4
    for demo in streamed:
        topics = _topics(demo)
        assert all(f'/{device}/tcp_pose' in topics for device in demo.meta.devices)


@pytest.mark.timeout(600)
def test_bimanual_quick_demo_answers_both_phones_of_a_rig_with_one_query(
        quick_run: tuple) -> None:
    _, report, _ = quick_run
    plan = BimanualDemoPlan.quick()
    episodes = report['pi']['per_episode']
    assert episodes and all(e['device'].startswith('sim_rig_') for e in episodes)
    paired = sum(e['paired_queries'] for e in episodes)
    assert paired > 0 and report['pi']['foresights'] >= 2 * paired
    versions = report['model_versions']       # the base first, then the trainer's, if any
    assert versions[0] == report['arms']['base']['version']
    assert all(v.startswith('online-') for v in versions[1:])
    assert report['trainer']['step'] == plan.base_steps + plan.finetune_steps
    assert report['latency_ms']['count'] == paired


@pytest.mark.timeout(600)
def test_bimanual_quick_demo_controls_plots_and_nodes(quick_run: tuple) -> None:
    _, report, _ = quick_run
    arms = report['arms']
    assert arms['demos']['expert_steps'] >= max(arms['instant_pi']['expert_steps'],
                                                 BimanualDemoPlan.quick().budget)
    assert arms['finetune_only']['expert_steps'] == 0
    assert {Path(p).name for p in report['plots']} == {
        'base.loss.png', 'losses.png', 'latency.png', 'scores.png'}
    for path in report['plots']:
        assert Path(path).read_bytes()[:8] == PNG
    assert set(report['trainer']['exit_codes']) == {
        'phone_bridge', 'validator', 'inference', 'trainer', 'dataset_writer'}
