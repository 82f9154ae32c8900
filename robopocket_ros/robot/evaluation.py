"""Evaluation through ROS: ``policy_runner`` driving ``sim_robot``, each its own process.

The simulated arm runs in lockstep (its own ``/clock``; the runner uses it as sim time)
and acts as the operator holding the enable; the runner gets the checkpoint. Both run
with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the caller's ``ROS_DOMAIN_ID``. When
the arm has run every episode it writes the scores, which come back as an
:class:`~robopocket_ros.sim.EvalResult` like the in-process evaluation's.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from robopocket_ros.robot.errors import RobotError
from robopocket_ros.sim import SIM_STATE_EXTRA, DifficultyName, EpisodeScore, EvalResult
from robopocket_ros.util.launcher import NodeSpec, Supervisor, default_spec

RUNNER_DIAGNOSTICS = '/policy_runner/diagnostics'
"""After a refused chunk (seen there) the simulated arm holds for one step at once..."""
NO_RETRY_S = 60.0
"""...and the runner queries from that step's observation, not the refused one again."""
IDLE_ADVANCE_S = 2.0
"""A step with neither a command nor a refusal (a lost message) waits this long (wall)."""


@dataclass(frozen=True)
class RosEvalRequest:
    """What to evaluate: the checkpoint, the layouts and how the runner runs it."""

    checkpoint: Path
    first_seed: int
    episodes: int
    difficulty: DifficultyName = 'normal'
    max_steps: int = 400
    device: str = 'auto'
    threads: int = 1
    need_image: bool = True
    extras: tuple[str, ...] = (SIM_STATE_EXTRA,)
    """The simulated extras streams the arm publishes (the policy's, ``SIM_EXTRAS``)."""
    timeout_s: float = 600.0


def ros_environment(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of the node processes: loopback discovery, the caller's domain."""
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def node_specs(request: RosEvalRequest, results: Path) -> list[NodeSpec]:
    """The two node processes of an evaluation."""
    flag = {True: 'true', False: 'false'}
    sim = default_spec('sim_robot', {
        'mode': 'lockstep', 'hold_enable': 'true', 'first_seed': str(request.first_seed),
        'episodes': str(request.episodes), 'max_steps': str(request.max_steps),
        'difficulty': request.difficulty, 'results_path': str(results),
        'publish_images': flag[request.need_image], 'idle_advance_s': str(IDLE_ADVANCE_S),
        'runner_diagnostics': RUNNER_DIAGNOSTICS,
        'extras': f'[{",".join(request.extras or (SIM_STATE_EXTRA,))}]'})
    runner = default_spec('policy_runner', {
        'checkpoint': str(request.checkpoint), 'device': request.device,
        'torch_threads': str(request.threads), 'use_sim_time': 'true',
        'retry_s': str(NO_RETRY_S)})
    return [sim, runner]


def evaluate_through_ros(request: RosEvalRequest, env: Mapping[str, str] | None = None,
                         poll_s: float = 0.1) -> EvalResult[EpisodeScore]:
    """Run the episodes through the two nodes and return their scores; a node that exits
    early, or no result within ``timeout_s``, raises RobotError naming its log."""
    with tempfile.TemporaryDirectory(prefix='robopocket-eval-ros-') as tmp:
        results = Path(tmp) / 'results.json'
        logs = Path(tmp) / 'logs'
        supervisor = Supervisor(node_specs(request, results), ros_environment(env), logs)
        supervisor.start()
        deadline = time.monotonic() + request.timeout_s
        try:
            while not results.exists():
                exited = supervisor.first_exit()
                if exited is not None or time.monotonic() > deadline:
                    what = (f'{exited[0]} exited with code {exited[1]}' if exited
                            else f'no result within {request.timeout_s:.0f} s')
                    raise RobotError(f'evaluation through ROS failed: {what}; '
                                     f'logs:\n{_tails(logs)}')
                time.sleep(poll_s)
            data = json.loads(results.read_text())
        finally:
            supervisor.stop()
    scores = tuple(EpisodeScore(points=int(p), block_points=tuple(b), sorted_order=tuple(o),
                                steps=int(s))
                   for p, b, o, s in zip(data['points'], data['block_points'],
                                         data['sorted_order'], data['steps'], strict=True))
    seeds = tuple(range(request.first_seed, request.first_seed + len(scores)))
    return EvalResult(seeds=seeds, scores=scores, queries=int(data['commands']))


def _tails(logs: Path, lines: int = 15) -> str:
    """The last lines of every node log."""
    out = []
    for log in sorted(logs.glob('*.log')):
        text = log.read_text(errors='replace').splitlines()[-lines:]
        out.append(f'--- {log.name}\n' + '\n'.join(text))
    return '\n'.join(out)
