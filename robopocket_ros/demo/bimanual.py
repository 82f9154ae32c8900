"""``robopocket demo --task bimanual``: the single-arm demo's phases for the two-arm bagging
task, with simulated rigs (two phones each) instead of phones (docs/demo.md, *Bimanual
demo*). The report has the single-arm demo's form, plus the rigs' devices."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from robopocket_ros.dataset import EpisodeRecord
from robopocket_ros.demo import bimanual_phases as rig_phases
from robopocket_ros.demo.bimanual_plan import BimanualDemoPlan
from robopocket_ros.demo.run import DemoTask, run_demo
from robopocket_ros.sim.bimanual_scoring import BIMANUAL_MAX_POINTS


def _rigs(plan: BimanualDemoPlan, corrections: Sequence[EpisodeRecord]
          ) -> dict[str, dict[str, Any]]:
    """The report's rig keys: each rig's devices (from its correction bags), the rig count."""
    return {'data': {'rigs': {rig: list(devices) for rig, devices in sorted(
                {(r.meta.rig, r.meta.devices) for r in corrections})}},
            'pi': {'rigs': plan.rigs}}


BIMANUAL = DemoTask(
    'bimanual', lambda root, seeds, plan, prefix: rig_phases.synthesise_rig_demos(
        root, seeds, prefix),
    rig_phases.control_seeds, rig_phases.evaluate_rig_checkpoint, BIMANUAL_MAX_POINTS,
    round_fn=rig_phases.rig_round, report_extras=_rigs)
"""The two-arm bagging demo with simulated rigs."""


def run_bimanual_demo(plan: BimanualDemoPlan, out: Path, env: Mapping[str, str] | None = None,
                      progress: bool = True) -> dict[str, Any]:
    """Run every phase into ``out``; returns the report (also written to report.json)."""
    return run_demo(plan, out, env, progress, BIMANUAL)
