"""``robopocket demo --quick`` end to end: real node processes, simulated phones, report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from robopocket_ros.dataset import DataRoot, EpisodeReader
from robopocket_ros.demo import DemoPlan
from robopocket_ros.demo.phases import evaluate_checkpoint
from robopocket_ros.policy import Checkpoint

PNG = b'\x89PNG\r\n\x1a\n'
CLI = [sys.executable, '-c', 'from robopocket_ros.cli import main; main()', 'demo']


pytestmark = pytest.mark.usefixtures('whole_system_alone')


PACE_RATE = 10.0
BUDGET = 800
FINETUNE_STEPS = 300
"""The quick run is paced (the quick study runs instant PI in real time): at 10 steps per
collected second the trainer's 300 finetuning steps take 30 s of collection, which the
round of 800 expert steps outlasts."""


@pytest.fixture(scope='module')
def quick_run(tmp_path_factory: pytest.TempPathFactory, ros_env_module: dict[str, str]
              ) -> tuple[Path, dict[str, object], dict[str, object], str]:
    out = tmp_path_factory.mktemp('demo') / 'out'
    proc = subprocess.run(
        [*CLI, '--quick', '--no-progress', '--out', str(out), '--pace-rate', str(PACE_RATE),
         '--budget', str(BUDGET), '--finetune-steps', str(FINETUNE_STEPS)],
        env=ros_env_module, capture_output=True, text=True, timeout=540)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-6000:]
    report = json.loads((out / 'report.json').read_text(encoding='utf8'))
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    return out, report, summary, log


@pytest.mark.timeout(600)
def test_quick_demo_reports_a_score_in_range_for_every_arm(quick_run: tuple) -> None:
    _, report, summary, _ = quick_run
    for arm in ('base', 'instant_pi', 'demos', 'finetune_only'):
        assert 0.0 <= report['arms'][arm]['score'] <= 1.0
        assert len(report['arms'][arm]['points']) == DemoPlan.quick().eval_episodes
    assert summary['instant_pi_score'] == report['arms']['instant_pi']['score']
    assert summary['base_score'] == report['arms']['base']['score']


@pytest.mark.timeout(600)
def test_paced_quick_demo_holds_the_trainer_steps_per_collected_second(quick_run: tuple
                                                                      ) -> None:
    _, report, _, log = quick_run
    paced = report['pi']['paced']
    assert paced['rate'] == PACE_RATE and not paced['trainer_stalled']
    assert paced['collected_s'] > 5 and paced['waited_steps'] > 0
    assert abs(paced['achieved'] - PACE_RATE) <= 0.1 * PACE_RATE, paced
    assert 'PACED' in log


@pytest.mark.timeout(600)
def test_quick_demo_scores_are_the_saved_checkpoints_scores(quick_run: tuple) -> None:
    import torch

    out, report, _, _ = quick_run
    plan = DemoPlan.quick()
    torch.set_num_threads(plan.base_threads)
    for arm, name in (('base', 'base.ckpt'), ('instant_pi', 'instant_pi.ckpt')):
        checkpoint = Checkpoint.load(out / name)
        assert checkpoint.version == report['arms'][arm]['version']
        points = [s.points for s in evaluate_checkpoint(checkpoint, plan).scores]
        assert points == report['arms'][arm]['points']


@pytest.mark.timeout(600)
def test_quick_demo_counts_every_correction_bag_the_writer_saved(quick_run: tuple) -> None:
    out, report, _, _ = quick_run
    bags = DataRoot(out / 'data').episodes(kind='correction')
    assert bags and all(b.meta.device.startswith('sim_pocket_') for b in bags)
    assert report['pi']['corrections_saved'] == len(bags) == report['data']['correction_bags']
    assert report['pi']['corrections_unsaved'] == 0
    assert report['pi']['expert_steps'] == sum(e['expert_steps']
                                               for e in report['pi']['per_episode'])


@pytest.mark.timeout(600)
def test_quick_demo_streams_some_demos_through_the_system_and_synthesises_the_rest(
        quick_run: tuple) -> None:
    out, report, _, _ = quick_run
    plan = DemoPlan.quick()
    demos = DataRoot(out / 'data').episodes(kind='demo', status='complete')
    streamed = [d for d in demos if d.meta.device.startswith('sim_pocket_')]
    assert len(streamed) == report['data']['streamed_demos'] == plan.streamed_demos
    assert len(demos) - len(streamed) == report['data']['synthesised_demos'] == plan.base_demos
    assert all(s['status'] == 'saved' and s['points'] == 9 for s in report['data']['streamed'])


LIVE_ONLY = ('camera/image/compressed', 'intervene', 'foresight/')
"""What only a take through the live system holds: the camera image (synthesised for an
image policy only), interventions and the inference node's foresight."""


def _topics(record: Any) -> dict[str, str]:
    """A bag's topics, the device's name replaced by ``<d>``, with their types."""
    with EpisodeReader(record) as reader:
        return {topic.replace(f'/{record.meta.device}/', '/<d>/'): msgtype
                for topic, (msgtype, _) in reader.topics().items()}


@pytest.mark.timeout(600)
def test_quick_demo_synthesised_bags_carry_the_topics_of_a_streamed_take(quick_run: tuple
                                                                          ) -> None:
    out = quick_run[0]
    demos = DataRoot(out / 'data').episodes(kind='demo', status='complete')
    synthesised = [d for d in demos if not d.meta.device.startswith('sim_pocket_')]
    streamed = _topics(next(d for d in demos if d.meta.device.startswith('sim_pocket_')))
    expected = {t: m for t, m in streamed.items() if not any(
        t.startswith(f'/<d>/{live}') for live in LIVE_ONLY)}
    assert {'/robot_description', '/<d>/validity', '/<d>/robot/joint_states',
            '/<d>/camera/camera_info', '/tf_static'} <= set(expected)
    for record in synthesised:                # the expert's frames, every one checked valid
        assert _topics(record) == expected
        assert record.meta.checked_frames == record.meta.frames > 0
        assert record.meta.invalid_frames == 0


@pytest.mark.timeout(600)
def test_quick_demo_phones_saw_the_trainer_publish_new_models(quick_run: tuple) -> None:
    _, report, _, _ = quick_run
    plan = DemoPlan.quick()
    versions = report['model_versions']
    assert len(versions) > 1
    assert versions[0] == report['arms']['base']['version']
    assert report['trainer']['step'] == plan.base_steps + FINETUNE_STEPS
    assert report['arms']['instant_pi']['finetune_steps'] == FINETUNE_STEPS
    assert report['latency_ms']['count'] > 0
    assert 0 < report['latency_ms']['p50'] <= report['latency_ms']['p95']
    # under load vs the served model alone (bare predict, measured after the system stopped)
    lat = report['latency_ms']
    assert 0 < lat['bare_p50'] <= lat['bare_p95']
    assert lat['p95_over_bare_p95'] == round(lat['p95'] / lat['bare_p95'], 2)


@pytest.mark.timeout(600)
def test_quick_demo_gives_the_demos_control_at_least_the_pi_expert_effort(
        quick_run: tuple) -> None:
    _, report, _, _ = quick_run
    arms = report['arms']
    assert arms['demos']['expert_steps'] >= max(arms['instant_pi']['expert_steps'], BUDGET)
    assert arms['finetune_only']['expert_steps'] == 0


@pytest.mark.timeout(600)
def test_quick_demo_writes_its_plots_and_stops_every_node(quick_run: tuple) -> None:
    out, report, _, _ = quick_run
    names = {Path(p).name for p in report['plots']}
    assert names == {'base.loss.png', 'losses.png', 'latency.png', 'scores.png'}
    for path in report['plots']:
        assert Path(path).read_bytes()[:8] == PNG
    assert set(report['trainer']['exit_codes']) == {
        'phone_bridge', 'validator', 'inference', 'trainer', 'dataset_writer'}
    for name in report['trainer']['exit_codes']:
        assert (out / 'logs' / f'{name}.log').is_file()


def test_demo_refuses_an_output_directory_with_earlier_data(tmp_path: Path,
                                                            ros_env: dict[str, str]) -> None:
    (tmp_path / 'data' / 'episodes').mkdir(parents=True)
    proc = subprocess.run(
        [*CLI, '--quick', '--out', str(tmp_path)], env=ros_env, capture_output=True,
        text=True, timeout=120)
    assert proc.returncode == 2                          # bad input, refused before any node
    assert 'already holds data from an earlier run' in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ['data']


@pytest.mark.timeout(300)
def test_ctrl_c_while_the_system_runs_stops_every_node(tmp_path: Path,
                                                        ros_env: dict[str, str]) -> None:
    import signal
    import time

    out = tmp_path / 'out'
    proc = subprocess.Popen([*CLI, '--quick', '--no-progress', '--out', str(out)],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 240
        while not list((out / 'data' / 'episodes').glob('*sim_pocket_*')):
            assert proc.poll() is None and time.monotonic() < deadline, 'no streamed demo'
            time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err[-3000:]
    pids = [int(line.rsplit('(pid ', 1)[1].rstrip(')')) for line in err.splitlines()
            if '] started ' in line and '(pid ' in line]
    assert len(pids) == 5
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert not (out / 'report.json').exists()
