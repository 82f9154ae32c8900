"""A user's own seeds and layouts: ``--seed-start``, ``--eval-seed`` (study) and
``--eval-seed`` (demo)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from robopocket_ros.demo.errors import DemoError
from robopocket_ros.demo.plan import EVAL_SEED, TRAIN_SEED, DemoPlan
from robopocket_ros.study import StudyError, StudyPlan
from robopocket_ros.study.plan import EVAL_BLOCK

CLI = [sys.executable, '-c', 'from robopocket_ros.cli import main; main()']


def test_the_study_runs_seeds_from_s_and_scores_the_kth_on_layouts_from_e():
    plan = StudyPlan.default(seeds=3, seed_start=40, eval_seed=500_000, obs=('object_map',))
    assert plan.seed_list() == [40, 41, 42]
    assert plan.cells() == [('object_map', 40), ('object_map', 41), ('object_map', 42)]
    for k, seed in enumerate(plan.seed_list()):
        arm = plan.arm_plan('object_map', seed)
        assert arm.eval_seeds() == list(range(500_000 + k * EVAL_BLOCK,
                                              500_000 + k * EVAL_BLOCK + 200))
        assert arm.base_seeds()[0] == TRAIN_SEED + seed * 100_000
        assert max(arm.eval_seeds()) < min(arm.base_seeds())
    default = StudyPlan.default()
    assert default.seed_list() == [0, 1, 2, 3, 4]
    assert default.obs == ('object_map', 'state')
    assert default.arm_plan('state', 2).eval_seeds()[0] == EVAL_SEED + 2 * EVAL_BLOCK
    # another seed range or other layouts are another study: resuming refuses it
    assert plan.fingerprint() != StudyPlan.default(seeds=3, seed_start=41, eval_seed=500_000,
                                                   obs=('object_map',)).fingerprint()


def test_seeds_and_layouts_out_of_range_are_refused():
    with pytest.raises(StudyError, match='--seed-start'):
        StudyPlan.default(seeds=5, seed_start=996)
    with pytest.raises(StudyError, match='--eval-seed'):
        StudyPlan.default(seeds=5, eval_seed=TRAIN_SEED - 3 * EVAL_BLOCK)
    with pytest.raises(StudyError, match='--eval-seed'):
        StudyPlan.default(eval_seed=-1)
    assert DemoPlan.default(eval_first=7, eval_episodes=50).eval_seeds() == list(range(7, 57))
    with pytest.raises(DemoError, match='--eval-seed'):
        DemoPlan.default(eval_first=TRAIN_SEED - 10)
    with pytest.raises(DemoError, match='--seed'):
        DemoPlan.default(seed=1000)


@pytest.mark.parametrize('args, message', [
    (['study', '--out', 'x', '--seed-start', '999'], '--seed-start'),
    (['study', '--out', 'x', '--eval-seed', '1999999'], '--eval-seed'),
    (['demo', '--out', 'x', '--eval-seed', '-5'], '--eval-seed'),
])
def test_bad_seed_options_get_one_line_and_exit_2(tmp_path, args, message):
    proc = subprocess.run([*CLI, *args], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and 'Traceback' not in proc.stderr
