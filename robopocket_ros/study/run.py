"""A whole study: every (obs, seed)'s units in order, finished units skipped, the report.

Rerunning the same command after an interruption goes on where it stopped: a unit whose
JSON exists is kept as it is, a unit without one is redone from an empty directory.
"""

from __future__ import annotations

import logging
import multiprocessing
import time
from collections.abc import Callable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from robopocket_ros.study import arms, report
from robopocket_ros.study.errors import StudyStopped
from robopocket_ros.study.plan import StudyPlan
from robopocket_ros.study.units import StudyDir

LOG = logging.getLogger(__name__)
SERIAL = ('base', 'instant_pi', 'offline_corrections')
WORKERS = 2
"""Arm units at once (one process and one torch thread each: the two cores)."""


def cell_units(plan: StudyPlan) -> list[str]:
    """The units of one (obs, seed), in the order they run."""
    return [*SERIAL, *(f'arm_{a}' for a in arms.arm_names(plan.multipliers))]


class Progress:
    """Counts units and estimates the time left from the finished units' durations."""

    def __init__(self, plan: StudyPlan, store: StudyDir, stop_after: int | None,
                 bar: bool) -> None:
        self.units = [(obs, seed, unit) for obs, seed in plan.cells()
                      for unit in cell_units(plan)]
        self.elapsed: dict[str, list[float]] = {}
        self.done: set[tuple[str, int, str]] = set()
        for key in self.units:
            record = store.done(*key)
            if record is not None:
                self._note(key, float(record.get('elapsed_s', 0.0)))
        self.stop_after = stop_after
        self.finished_now = 0
        self.start = time.monotonic()
        self.bar: Any = None
        if bar:
            from tqdm import tqdm

            self.bar = tqdm(total=len(self.units), initial=len(self.done), unit='unit',
                            dynamic_ncols=True)

    def _note(self, key: tuple[str, int, str], elapsed: float) -> None:
        self.done.add(key)
        self.elapsed.setdefault(key[2].split('_x')[0], []).append(elapsed)

    def _estimate(self, unit: str) -> float | None:
        times = self.elapsed.get(unit.split('_x')[0])
        return sum(times) / len(times) if times else None

    def eta_s(self) -> float | None:
        """Seconds left (arm units two at a time); None while a kind of unit is unmeasured."""
        total = 0.0
        for key in self.units:
            if key in self.done:
                continue
            estimate = self._estimate(key[2])
            if estimate is None:
                return None
            total += estimate / (WORKERS if key[2].startswith('arm_') else 1)
        return total

    def forget(self, obs: str, seed: int) -> None:
        """One (obs, seed) is redone: its units are no longer done."""
        self.done = {key for key in self.done if key[:2] != (obs, seed)}

    def started(self, key: tuple[str, int, str]) -> None:
        """Log a unit's start."""
        LOG.info('unit %s/seed-%d/%s: started (%d of %d done)', *key, len(self.done),
                 len(self.units))

    def finished(self, key: tuple[str, int, str], elapsed: float) -> None:
        """Log a unit's end with the time it took and the ETA; stop if asked to."""
        self._note(key, elapsed)
        self.finished_now += 1
        eta = self.eta_s()
        LOG.info('unit %s/seed-%d/%s: finished in %.0f s; %d of %d done, %.0f s elapsed, ETA %s',
                 *key, elapsed, len(self.done), len(self.units), time.monotonic() - self.start,
                 'after the first (obs, seed)' if eta is None else f'{eta / 60:.0f} min')
        if self.bar is not None:
            self.bar.update(1)

    @property
    def stop_now(self) -> bool:
        """Whether the run has finished as many units as it was asked to."""
        return self.stop_after is not None and self.finished_now >= self.stop_after

    def close(self) -> None:
        """Close the progress bar."""
        if self.bar is not None:
            self.bar.close()


def _run_unit(store: StudyDir, progress: Progress, key: tuple[str, int, str],
              body: Callable[[Path], dict[str, Any]]) -> dict[str, Any]:
    record = store.done(*key)
    if record is not None:
        return record
    progress.started(key)
    t0 = time.monotonic()
    record = {**body(store.fresh(*key)), 'elapsed_s': round(time.monotonic() - t0, 1)}
    store.finish(*key, record)
    progress.finished(key, record['elapsed_s'])
    if progress.stop_now:
        raise StudyStopped
    return record


def _arm_job(arm: str, plan: Any, cell: str, work: str, records: dict[str, Any]
             ) -> dict[str, Any]:
    t0 = time.monotonic()
    record = arms.arm_unit(arm, plan, Path(cell), Path(work), records)
    return {**record, 'elapsed_s': round(time.monotonic() - t0, 1)}


def _run_arms(store: StudyDir, progress: Progress, plan: StudyPlan, obs: str, seed: int,
              records: dict[str, Any]) -> None:
    """The arm units of one (obs, seed), two at a time, longest first."""
    arm_plan = plan.arm_plan(obs, seed)
    order = [*(f'demos_x{k}' for k in sorted(plan.multipliers, reverse=True)), 'offline_pi',
             'finetune_only', 'instant_pi', 'base']
    todo = [a for a in order if store.done(obs, seed, f'arm_{a}') is None]
    if not todo:
        return
    cell = store.cell(obs, seed)
    with ProcessPoolExecutor(max_workers=WORKERS,
                             mp_context=multiprocessing.get_context('spawn')) as pool:
        running: dict[Future[dict[str, Any]], tuple[str, int, str]] = {}
        while todo or running:
            while todo and len(running) < WORKERS and not progress.stop_now:
                key = (obs, seed, f'arm_{todo.pop(0)}')
                progress.started(key)
                running[pool.submit(_arm_job, key[2].removeprefix('arm_'), arm_plan,
                                    str(cell), str(store.fresh(*key)), records)] = key
            if not running:
                break
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for job in done:
                key = running.pop(job)
                record = job.result()
                store.finish(*key, record)
                progress.finished(key, record['elapsed_s'])
    if progress.stop_now:
        raise StudyStopped


def run_cell(store: StudyDir, progress: Progress, plan: StudyPlan, obs: str, seed: int,
             env: Mapping[str, str] | None, bars: bool) -> None:
    """Every unit of one (obs, seed)."""
    arm_plan = plan.arm_plan(obs, seed)
    cell = store.cell(obs, seed)
    lost = store.lost_inputs(obs, seed, cell_units(plan), SERIAL)
    if lost:
        LOG.warning('%s/seed-%d: the files of the finished %s are gone and later units need '
                    'them: the cell is redone from its base', obs, seed, ', '.join(lost))
        store.restart_cell(obs, seed)
        progress.forget(obs, seed)
    base = _run_unit(store, progress, (obs, seed, 'base'),
                     lambda work: arms.base_unit(arm_plan, work, bars))
    pi = _run_unit(store, progress, (obs, seed, 'instant_pi'),
                   lambda work: arms.instant_pi_unit(arm_plan, work, cell / 'base',
                                                     int(base['steps']), env))
    offline = _run_unit(store, progress, (obs, seed, 'offline_corrections'),
                        lambda work: arms.offline_corrections_unit(
                            arm_plan, work, cell / 'base', arms.effort(pi, arm_plan)))
    _run_arms(store, progress, plan, obs, seed,
              {'base': base, 'instant_pi': pi, 'offline_corrections': offline})


def run_study(plan: StudyPlan, out: Path, env: Mapping[str, str] | None = None,
              progress: bool = True, stop_after: int | None = None) -> dict[str, Any]:
    """Run (or resume) the study in ``out``; returns the report (also ``report.json``).
    ``stop_after``: raise StudyStopped once this many units have finished in this run."""
    store = StudyDir(out)
    resumed = store.claim(plan)
    tracker = Progress(plan, store, stop_after, progress)
    LOG.info('%s study %s in %s: %d (obs, seed) cells, %d units, %d already finished',
             'resuming' if resumed else 'starting', plan.fingerprint(), out,
             len(plan.cells()), len(tracker.units), len(tracker.done))
    try:
        for obs, seed in plan.cells():
            run_cell(store, tracker, plan, obs, seed, env, progress)
    finally:
        tracker.close()
    return report.write(plan, store, time.monotonic() - tracker.start)
