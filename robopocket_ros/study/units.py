"""A study directory that survives interruptions.

Layout of ``DIR``::

    plan.json                       the plan and its fingerprint (a changed plan is refused)
    <obs>/seed-<s>/<unit>.json      one finished unit (written atomically, last)
    <obs>/seed-<s>/<unit>/          that unit's files (checkpoints, data roots, logs)
    report.json, scores.png         the report, once every unit has finished

A unit is finished exactly when its JSON exists; a unit directory without its JSON is
what an interrupted run left and is deleted before the unit runs again. A cell whose units
have all finished needs only their JSONs (the report reads nothing else), so a study can be
carried to another machine as ``plan.json`` and the finished cells' JSONs; a cell that is
still running needs the files of its finished ``base``, ``instant_pi`` and
``offline_corrections`` units, and is redone whole where they are gone.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from robopocket_ros.study.errors import StudyError
from robopocket_ros.study.plan import StudyPlan
from robopocket_ros.util.atomic import remove_partial_writes, write_atomic

PLAN_FILE = 'plan.json'


class StudyDir:
    """The files of one study."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def check(self, plan: StudyPlan) -> bool:
        """Whether ``plan`` resumes the study here (False: a new one, nothing is written);
        raises StudyError for a file, a foreign non-empty folder or a different plan."""
        if self.root.exists() and not self.root.is_dir():
            raise StudyError(f'--out {self.root} exists and is not a directory')
        path = self.root / PLAN_FILE
        if not path.is_file():
            if self.root.is_dir() and any(self.root.iterdir()):
                raise StudyError(f'{self.root} is not empty and holds no {PLAN_FILE}: choose a '
                                 'new --out (or delete that directory)')
            return False
        try:
            stored = json.loads(path.read_text(encoding='utf8'))
            fingerprint, old = str(stored['fingerprint']), dict(stored['plan'])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise StudyError(f'{path} is unreadable ({exc}): choose a new --out') from exc
        if fingerprint != plan.fingerprint():
            changed = ', '.join(differences(old, plan.to_dict())) or 'the fingerprint'
            raise StudyError(f'{self.root} holds a study of a different plan (changed: '
                             f'{changed}): rerun it with the options it was started with, or '
                             'choose a new --out')
        return True

    def claim(self, plan: StudyPlan) -> bool:
        """:meth:`check`, then write ``plan.json`` for a new study; returns whether the
        study resumes."""
        if self.check(plan):
            return True
        self.root.mkdir(parents=True, exist_ok=True)
        write_atomic(self.root / PLAN_FILE, json.dumps({'fingerprint': plan.fingerprint(),
                                                        'plan': plan.to_dict()}, indent=1))
        return False

    def cell(self, obs: str, seed: int) -> Path:
        """The directory of one (obs, seed)."""
        return self.root / obs / f'seed-{seed}'

    def unit_file(self, obs: str, seed: int, unit: str) -> Path:
        """The JSON that marks a unit finished."""
        return self.cell(obs, seed) / f'{unit}.json'

    def done(self, obs: str, seed: int, unit: str) -> dict[str, Any] | None:
        """A finished unit's record, None if it has not finished."""
        path = self.unit_file(obs, seed, unit)
        remove_partial_writes(path)
        try:
            data = json.loads(path.read_text(encoding='utf8'))
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            raise StudyError(f'{path} is unreadable ({exc}): delete it to redo that unit') from exc
        if not isinstance(data, dict):
            raise StudyError(f'{path} is not a unit record: delete it to redo that unit')
        return data

    def fresh(self, obs: str, seed: int, unit: str) -> Path:
        """The unit's directory, emptied (what an interrupted attempt left goes)."""
        work = self.cell(obs, seed) / unit
        if work.exists():
            shutil.rmtree(work)
        work.mkdir(parents=True)
        return work

    def work(self, obs: str, seed: int, unit: str) -> Path:
        """A unit's directory (of a finished unit: its files)."""
        return self.cell(obs, seed) / unit

    def lost_inputs(self, obs: str, seed: int, units: list[str], inputs: tuple[str, ...]
                    ) -> list[str]:
        """The ``inputs`` units that finished but whose files are gone, where some of
        ``units`` (the cell's) still has to run; empty when the cell can go on."""
        if all(self.done(obs, seed, unit) is not None for unit in units):
            return []
        return [unit for unit in inputs
                if self.done(obs, seed, unit) is not None
                and not self.work(obs, seed, unit).is_dir()]

    def restart_cell(self, obs: str, seed: int) -> None:
        """Forget every unit of one (obs, seed): its JSONs and files go."""
        cell = self.cell(obs, seed)
        if cell.exists():
            shutil.rmtree(cell)

    def finish(self, obs: str, seed: int, unit: str, record: dict[str, Any]) -> Path:
        """Mark a unit finished with its record."""
        return write_atomic(self.unit_file(obs, seed, unit), json.dumps(record, indent=1))


def differences(old: dict[str, Any], new: dict[str, Any], prefix: str = '') -> list[str]:
    """Dotted names of the values that differ between two plan dicts."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += differences(a, b, f'{prefix}{key}.')
        elif a != b:
            out.append(f'{prefix}{key} {a!r} -> {b!r}')
    return out
