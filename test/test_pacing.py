"""Paced mode's rule: operators wait until the trainer made R steps per collected second."""

from __future__ import annotations

import pytest

from robopocket_ros.sim import SimError
from robopocket_ros.sim.pacing import TrainerPace


def test_operators_wait_for_r_steps_per_collected_second_once_the_trainer_trains():
    pace = TrainerPace(rate=10.0, phones=2)
    pace.trainer(500, 'waiting_for_corrections')
    pace.collected(0.1)
    assert not pace.behind() and pace.collected_s == 0.0     # nothing to train on yet
    pace.trainer(500, 'training')
    for _ in range(4):          # two phones, two control steps each: 0.2 s of collection
        pace.collected(0.1)
    assert pace.collected_s == pytest.approx(0.2)
    assert pace.behind()        # 0 of 2 steps
    pace.trainer(501, 'yielding')
    assert pace.behind()
    pace.trainer(502, 'training')
    assert not pace.behind() and pace.achieved == pytest.approx(10.0)
    pace.collected(2.0)
    assert pace.behind()
    pace.trainer(510, 'finished')                # the last step: nobody waits any more
    assert not pace.behind()
    pace.collected(1.0)
    assert pace.collected_s == pytest.approx(1.2)


def test_a_stuck_trainer_is_not_waited_for():
    pace = TrainerPace(rate=10.0, phones=1, stall_s=0.0)
    pace.trainer(7, 'training')
    pace.collected(1.0)
    assert not pace.behind() and pace.stalled
    with pytest.raises(SimError, match='positive rate'):
        TrainerPace(rate=0.0, phones=1)
