"""``robopocket study``: the quick study end to end through the real nodes, interrupted and
resumed; a changed plan refused; the bootstrap; the image arm's in-process units."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robopocket_ros.dataset import DataRoot
from robopocket_ros.demo.phases import evaluate_checkpoint
from robopocket_ros.policy import Checkpoint
from robopocket_ros.study import StudyError, StudyPlan
from robopocket_ros.study.arms import (
    MODEL,
    arm_names,
    arm_unit,
    base_unit,
    offline_corrections_unit,
)
from robopocket_ros.study.plan import EVAL_BLOCK, EVAL_SEED, ArmPlan
from robopocket_ros.study.run import SERIAL, cell_units
from robopocket_ros.study.stats import bootstrap
from robopocket_ros.study.units import StudyDir

PNG = b'\x89PNG\r\n\x1a\n'
CLI = [sys.executable, '-c', 'from robopocket_ros.cli import main; main()', 'study']


pytestmark = pytest.mark.usefixtures('whole_system_alone')


def _study(out: Path, env: dict[str, str], *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, '--quick', '--no-progress', '--out', str(out), *extra],
                          env=env, capture_output=True, text=True, timeout=540)


@pytest.fixture(scope='module')
def quick_study(tmp_path_factory: pytest.TempPathFactory, ros_env_module: dict[str, str]
                ) -> dict[str, Any]:
    """The quick study stopped after its first two units, then the same command again."""
    out = tmp_path_factory.mktemp('study') / 'out'
    first = _study(out, ros_env_module, '--stop-after', '2')
    assert first.returncode == 0, (first.stdout + first.stderr)[-6000:]
    assert not (out / 'report.json').exists()
    cell = out / 'state' / 'seed-0'
    finished = sorted(cell.glob('*.json'))
    kept = {p: p.stat().st_mtime_ns for p in
            [*finished, cell / 'base' / 'base.ckpt', cell / 'instant_pi' / MODEL]}
    stray = cell / 'offline_corrections' / 'left_by_an_interrupted_run'
    stray.parent.mkdir()
    stray.write_text('half done', encoding='utf8')
    second = _study(out, ros_env_module)
    log = second.stdout + second.stderr
    assert second.returncode == 0, log[-6000:]
    report = json.loads((out / 'report.json').read_text(encoding='utf8'))
    return {'out': out, 'cell': cell, 'first': first, 'finished': finished, 'kept': kept,
            'stray': stray, 'log': log, 'report': report,
            'summary': json.loads(second.stdout.strip().splitlines()[-1])}


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_quick_study_resumes_without_redoing_finished_units(quick_study: dict[str, Any]
                                                            ) -> None:
    first = quick_study['first']
    assert 'stopped after 2 finished units' in first.stderr
    assert [p.stem for p in quick_study['finished']] == ['base', 'instant_pi']
    for path, mtime in quick_study['kept'].items():
        assert path.stat().st_mtime_ns == mtime, f'{path} was recomputed'
    log = quick_study['log']
    assert 'resuming study' in log and '2 already finished' in log
    assert 'seed-0/base: started' not in log and 'seed-0/instant_pi: started' not in log
    assert 'seed-0/offline_corrections: started' in log
    assert not quick_study['stray'].exists()        # the half-done unit began from scratch
    names = arm_names(StudyPlan.quick().multipliers)
    assert sorted(p.stem for p in quick_study['cell'].glob('*.json')) == sorted(
        [*SERIAL, *(f'arm_{a}' for a in names)])


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_quick_study_report_has_every_arm_interval_and_claim(quick_study: dict[str, Any]
                                                             ) -> None:
    report, plan = quick_study['report'], StudyPlan.quick()
    assert report['fingerprint'] == plan.fingerprint()
    stored = json.loads((quick_study['out'] / 'plan.json').read_text(encoding='utf8'))
    assert stored['fingerprint'] == plan.fingerprint() and stored['plan'] == plan.to_dict()
    part = report['obs']['state']
    assert set(part['arms']) == set(arm_names(plan.multipliers))
    for arm in part['arms'].values():
        s = arm['score']
        assert 0.0 <= s['low'] <= s['mean'] <= s['high'] <= 1.0
    for name in ('pi_minus_demos_b', 'pi_minus_demos_2b'):
        d = part['differences'][name]
        assert d['low'] <= d['mean'] <= d['high']
    claims = part['claims']
    assert claims['pi_at_least_demos_2b']['holds'] == (
        part['differences']['pi_minus_demos_2b']['mean'] >= 0)
    assert claims['pi_above_demos_b']['holds'] == (part['differences']['pi_minus_demos_b']['low']
                                                   > 0)
    summary = quick_study['summary']
    assert summary['state']['instant_pi_score'] == part['arms']['instant_pi']['score']['mean']
    assert [Path(p).name for p in report['plots']] == ['scores.png']
    assert Path(report['plots'][0]).read_bytes()[:8] == PNG


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_quick_study_numbers_agree_with_the_files(quick_study: dict[str, Any]) -> None:
    cell, part = quick_study['cell'], quick_study['report']['obs']['state']
    plan = StudyPlan.quick()
    unit = {p.stem: json.loads(p.read_text(encoding='utf8')) for p in cell.glob('*.json')}
    for name, arm in part['arms'].items():
        record = unit[f'arm_{name}']
        assert len(record['points']) == plan.arm.eval_episodes
        assert record['layouts'] == [EVAL_SEED, EVAL_SEED + plan.arm.eval_episodes - 1]
        assert arm['score']['mean'] == pytest.approx(np.mean(record['points']) / 9, abs=1e-4)
        assert arm['per_seed'][0]['expert_steps'] == record['expert_steps']
        assert Checkpoint.load(cell / record['checkpoint']).version == record['version']
    pi = unit['instant_pi']
    bags = DataRoot(cell / 'instant_pi' / 'data').episodes(kind='correction')
    assert pi['episodes'] == pi['correction_bags'] == len(bags) > 0
    assert pi['expert_steps'] == sum(e['expert_steps'] for e in pi['per_episode'])
    assert pi['operator_steps'] == pi['expert_steps'] + sum(e['policy_steps']
                                                           for e in pi['per_episode'])
    assert unit['arm_instant_pi']['expert_steps'] == pi['expert_steps']
    offline = unit['offline_corrections']
    bags = DataRoot(cell / 'offline_corrections' / 'data').episodes(kind='correction')
    assert offline['episodes'] == len(bags) > 0
    assert offline['expert_steps'] == sum(b.meta.frames - 1 for b in bags) >= offline['target']
    assert offline['target'] == max(plan.arm.budget, pi['expert_steps'])
    for k in plan.multipliers:
        demos = DataRoot(cell / f'arm_demos_x{k}' / 'control_demos').episodes(kind='demo')
        record = unit[f'arm_demos_x{k}']
        assert record['episodes'] == len(demos)
        assert record['expert_steps'] == record['operator_steps'] == sum(
            d.meta.frames - 1 for d in demos) >= k * offline['target']
    # the score in the report is the saved checkpoint's score
    arm_plan = plan.arm_plan('state', 0)
    model = Checkpoint.load(cell / 'instant_pi' / MODEL)
    assert [s.points for s in evaluate_checkpoint(model, arm_plan).scores] == unit[
        'arm_instant_pi']['points']


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_finished_study_carried_as_its_json_files_reports_without_running(
        quick_study: dict[str, Any], tmp_path: Path, ros_env: dict[str, str]) -> None:
    out = quick_study['out']
    for path in [out / 'plan.json', *out.glob('*/seed-*/*.json')]:
        target = tmp_path / path.relative_to(out)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, target)
    proc = _study(tmp_path, ros_env)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    assert ': started' not in proc.stderr
    carried = json.loads((tmp_path / 'report.json').read_text(encoding='utf8'))
    assert carried['obs'] == quick_study['report']['obs']


def test_a_running_cell_whose_finished_inputs_are_gone_is_redone_whole(tmp_path: Path) -> None:
    store, units = StudyDir(tmp_path), cell_units(StudyPlan.quick())
    for unit in ('base', 'instant_pi'):
        store.fresh('state', 0, unit)
        store.finish('state', 0, unit, {'steps': 1})
    assert store.lost_inputs('state', 0, units, SERIAL) == []         # it can go on
    shutil.rmtree(store.work('state', 0, 'base'))                      # carried without files
    assert store.lost_inputs('state', 0, units, SERIAL) == ['base']
    store.restart_cell('state', 0)
    assert store.done('state', 0, 'base') is None and not store.cell('state', 0).exists()
    store.cell('state', 1).mkdir(parents=True)
    for unit in units:                                 # a finished cell needs only its JSONs
        store.finish('state', 1, unit, {})
    assert store.lost_inputs('state', 1, units, SERIAL) == []


def test_a_changed_plan_is_refused_and_nothing_is_touched(tmp_path: Path,
                                                           ros_env: dict[str, str]) -> None:
    plan = StudyPlan.quick()
    (tmp_path / 'plan.json').write_text(json.dumps(
        {'fingerprint': plan.fingerprint(), 'plan': plan.to_dict()}), encoding='utf8')
    before = (tmp_path / 'plan.json').stat().st_mtime_ns
    proc = _study(tmp_path, ros_env, '--seeds', '2')
    assert proc.returncode == 2                               # bad input
    assert 'holds a study of a different plan' in proc.stderr and 'seeds 1 -> 2' in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ['plan.json']
    assert (tmp_path / 'plan.json').stat().st_mtime_ns == before


def test_a_directory_with_other_files_is_refused(tmp_path: Path, ros_env: dict[str, str]
                                                 ) -> None:
    (tmp_path / 'notes.txt').write_text('mine', encoding='utf8')
    proc = _study(tmp_path, ros_env)
    assert proc.returncode == 2 and 'holds no plan.json' in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ['notes.txt']


def test_bad_study_options_are_usage_errors(tmp_path: Path, ros_env: dict[str, str]) -> None:
    for options in (('--seeds', '11'), ('--obs', 'telepathy'), ('--obs', 'state', 'state')):
        proc = _study(tmp_path / 'out', ros_env, *options)
        assert proc.returncode == 2, proc.stderr
    assert not (tmp_path / 'out').exists()


def test_each_seed_has_its_own_layouts_and_every_arm_of_a_seed_the_same() -> None:
    plan = StudyPlan.default()
    assert plan.seeds >= 5 and plan.arm.eval_episodes >= 200
    layouts = [set(plan.arm_plan(obs, s).eval_seeds()) for obs in plan.obs
               for s in range(plan.seeds)]
    for s in range(plan.seeds):
        assert plan.arm_plan(plan.obs[0], s).eval_seeds()[0] == EVAL_SEED + s * EVAL_BLOCK
        assert plan.arm_plan(plan.obs[0], s).eval_seeds() == plan.arm_plan(
            plan.obs[-1], s).eval_seeds()
    per_seed = layouts[:plan.seeds]
    for i in range(plan.seeds):
        for j in range(i):
            assert not per_seed[i] & per_seed[j]
    training = set(plan.arm_plan(plan.obs[0], 0).base_seeds())
    assert not training & set().union(*layouts)


def test_study_plan_checks_its_values() -> None:
    with pytest.raises(StudyError, match='multipliers'):
        StudyPlan.quick(multipliers=(1, 4))
    with pytest.raises(StudyError, match='device'):
        StudyPlan.quick().with_device('tpu')
    assert StudyPlan.quick().fingerprint() != StudyPlan.quick(seeds=2).fingerprint()
    assert StudyPlan.quick().with_device('cuda').arm_plan('state', 0).online_config(
        ).device == 'cuda'


# -- statistics -------------------------------------------------------------------------------

def _scores(rng: np.random.Generator, seeds: int = 5, layouts: int = 200, shift: float = 0.1
            ) -> dict[str, np.ndarray]:
    """Two arms scored on the same layouts: layout difficulty dominates, b = a + shift."""
    difficulty = rng.uniform(0.0, 0.8, size=(seeds, layouts)) + rng.normal(0, 0.05, (seeds, 1))
    a = difficulty + rng.normal(0, 0.02, size=(seeds, layouts))
    return {'a': a, 'b': a + shift + rng.normal(0, 0.02, size=(seeds, layouts))}


def test_bootstrap_interval_covers_a_known_difference() -> None:
    scores = _scores(np.random.default_rng(1))
    out = bootstrap(scores, {'b_minus_a': ('b', 'a')}, reps=1000, seed=3)
    d = out['b_minus_a']
    assert d.low <= 0.1 <= d.high
    assert d.low > 0.0                                  # the arms clearly differ
    assert abs(d.mean - float(scores['b'].mean() - scores['a'].mean())) < 1e-12
    for arm in ('a', 'b'):
        assert out[arm].low <= float(scores[arm].mean()) <= out[arm].high


def test_paired_bootstrap_is_narrower_than_unpaired_on_paired_data() -> None:
    scores = _scores(np.random.default_rng(2))
    paired = bootstrap(scores, {'d': ('b', 'a')}, reps=1000, seed=0)['d']
    unpaired = bootstrap(scores, {'d': ('b', 'a')}, reps=1000, seed=0, paired=False)['d']
    assert paired.mean == unpaired.mean
    assert (paired.high - paired.low) * 3 < unpaired.high - unpaired.low
    assert unpaired.low <= 0.1 <= unpaired.high


def test_bootstrap_is_reproducible_and_checks_its_input() -> None:
    scores = _scores(np.random.default_rng(4), seeds=3, layouts=20)
    once = bootstrap(scores, {'d': ('b', 'a')}, reps=200, seed=7)
    assert once == bootstrap(scores, {'d': ('b', 'a')}, reps=200, seed=7)
    assert once != bootstrap(scores, {'d': ('b', 'a')}, reps=200, seed=8)
    with pytest.raises(StudyError, match='same'):
        bootstrap({'a': np.zeros((2, 3)), 'b': np.zeros((2, 4))}, {}, reps=100)
    with pytest.raises(StudyError, match='compare'):
        bootstrap(scores, {'d': ('b', 'c')}, reps=100)


# -- the image arm, in-process, tiny ---------------------------------------------------------

@pytest.mark.slow
@pytest.mark.timeout(600)
def test_image_study_units_run_on_the_cpu(tmp_path: Path) -> None:
    """The units that need no nodes, for an image policy (tiny sizes): base, offline
    corrections with images, an offline-PI finetune and its score on the seed's layouts."""
    plan = ArmPlan.quick(obs='image', base_demos=2, streamed_demos=0, base_steps=2,
                         eval_episodes=1, budget=10, finetune_steps=2, finetune_batch=4,
                         phones=1, pi_max_steps=24, eval_first=EVAL_SEED + EVAL_BLOCK)
    cell = tmp_path / 'image' / 'seed-0'
    (cell / 'base').mkdir(parents=True)
    base = base_unit(plan, cell / 'base', progress=False)
    assert base['steps'] == 2
    assert Checkpoint.load(cell / 'base' / 'base.ckpt').config.observation.image_size == 96
    (cell / 'offline_corrections').mkdir()
    offline = offline_corrections_unit(plan, cell / 'offline_corrections', cell / 'base', 10)
    bags = DataRoot(cell / 'offline_corrections' / 'data').episodes(kind='correction')
    assert offline['expert_steps'] >= 10 and len(bags) == offline['episodes']
    # the PI trainer's demo pool stands in for the nodes' data root (no nodes here)
    (cell / 'instant_pi').mkdir()
    shutil.copytree(cell / 'base' / 'data', cell / 'instant_pi' / 'data')
    records = {'instant_pi': {'expert_steps': 10, 'operator_steps': 20, 'episodes': 1,
                              'finetune_steps': 2}, 'offline_corrections': offline}
    (cell / 'arm_offline_pi').mkdir()
    arm = arm_unit('offline_pi', plan, cell, cell / 'arm_offline_pi', records)
    assert arm['finetune_steps'] == 2 and arm['expert_steps'] == offline['expert_steps']
    assert arm['layouts'] == [EVAL_SEED + EVAL_BLOCK] * 2 and len(arm['points']) == 1
