"""End to end through ROS: a small trained policy drives the simulated arm via policy_runner
(in-process nodes over real DDS), and ``robopocket eval --through-ros`` (the two nodes as
their own processes) scores the same layouts as the in-process evaluation."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import spinning, wait_until
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter
from robot_helpers import trained_sim_checkpoint
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from robopocket_ros.cli import main
from robopocket_ros.msg_adapters.robot import events_from_array, joint_trajectory_from_msg
from robopocket_ros.nodes.kit.qos import EVENTS, STREAM_SUB
from robopocket_ros.nodes.policy_runner import PolicyRunnerNode
from robopocket_ros.nodes.sim_robot import SimRobotNode
from robopocket_ros.robot.runner import RunnerEvent
from robopocket_ros.sim import PERCEIVED_STATE_SPEC, SimError, sim_extras
from robopocket_ros.wire.decode import joints_of

SEED = 1_000_000


@pytest.fixture(scope='module')
def policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.set_num_threads(1)
    return trained_sim_checkpoint(tmp_path_factory.mktemp('policy') / 'sim.ckpt')


@pytest.fixture(scope='module')
def perceived_policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.set_num_threads(1)
    return trained_sim_checkpoint(tmp_path_factory.mktemp('policy') / 'perceived.ckpt',
                                  spec=PERCEIVED_STATE_SPEC)


def test_a_checkpoint_drives_the_simulated_arm_through_ros(
        ros_context: Context, executor: Executor, policy: Path, tmp_path: Path) -> None:
    results = tmp_path / 'scores.json'
    sim = SimRobotNode(context=ros_context, parameter_overrides=[
        Parameter('mode', value='lockstep'), Parameter('hold_enable', value=True),
        Parameter('episodes', value=2), Parameter('max_steps', value=60),
        Parameter('first_seed', value=SEED), Parameter('publish_images', value=False),
        Parameter('runner_diagnostics', value='/policy_runner/diagnostics'),
        Parameter('results_path', value=str(results))])
    runner = PolicyRunnerNode(context=ros_context, parameter_overrides=[
        Parameter('checkpoint', value=str(policy)), Parameter('device', value='cpu'),
        Parameter('use_sim_time', value=True), Parameter('retry_s', value=60.0)])
    watcher = Node('watcher', context=ros_context)
    events: list[RunnerEvent] = []
    joints: list[np.ndarray] = []
    lock = threading.Lock()

    def on_diag(msg: DiagnosticArray) -> None:
        with lock:
            events.extend(events_from_array(msg))

    def on_joints(msg: JointState) -> None:
        with lock:
            joints.append(joints_of(msg)[1])

    watcher.create_subscription(DiagnosticArray, '/policy_runner/diagnostics', on_diag, EVENTS)
    watcher.create_subscription(JointState, '/joint_states', on_joints, STREAM_SUB)
    commands: list[JointTrajectory] = []
    watcher.create_subscription(JointTrajectory, '/joint_trajectory_controller/joint_trajectory',
                                commands.append, 10)
    with spinning(executor, sim, runner, watcher):
        wait_until(results.exists, 60.0, 'two episodes')
        wait_until(lambda: len([e for e in events if e.kind == 'sent']) >= sim.commands,
                   5.0, 'the diagnostics')
    data = json.loads(results.read_text())
    assert data['episodes'] == 2 and len(data['points']) == 2
    sent = [e for e in events if e.kind == 'sent']
    assert data['commands'] == len(sent) > 0
    # the arm went exactly where the first chunk sent it
    first = joint_trajectory_from_msg(commands[0]).positions[-1]
    assert min(np.abs(q[:-1] - first).max() for q in joints) < 1e-9
    assert np.abs(joints[0][:-1] - first).max() > 1e-3
    assert {e.values['model_version'] for e in sent} == {runner.server.version}


@pytest.mark.parametrize('observed', ['sim_state', 'perceived_state'])
def test_eval_through_ros_scores_the_layouts_like_the_in_process_eval(
        observed: str, request: pytest.FixtureRequest, domain_id: int,
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    policy = request.getfixturevalue('policy' if observed == 'sim_state' else 'perceived_policy')
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    reports = {}
    for through in (False, True):
        with pytest.raises(SystemExit) as exit_info:
            main(['eval', '--checkpoint', str(policy), '--episodes', '3', '--seed', str(SEED),
                  '--max-steps', '100', '--device', 'cpu', '--timeout', '120',
                  *(['--through-ros'] if through else [])])
        assert exit_info.value.code == 0
        reports[through] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    ros, local = reports[True], reports[False]
    print(f'in-process {local["mean_score"]}, through ROS {ros["mean_score"]}')
    assert ros['through_ros'] and not local['through_ros']
    assert ros['episodes'] == local['episodes'] == 3 and ros['first_seed'] == SEED
    assert ros['queries'] > 0
    # the same layouts, the same policy: within the noise of three episodes (one block)
    assert abs(ros['mean_score'] - local['mean_score']) <= 3 / 9 + 1e-9


def test_the_arm_publishes_the_extras_it_is_asked_for(ros_context: Context,
                                                     executor: Executor) -> None:
    sim = SimRobotNode(context=ros_context, parameter_overrides=[
        Parameter('mode', value='lockstep'), Parameter('first_seed', value=SEED),
        Parameter('publish_images', value=False),
        Parameter('extras', value=['sim_state', 'perceived_state'])])
    watcher = Node('watcher', context=ros_context)
    heard: dict[str, list[np.ndarray]] = {'sim_state': [], 'perceived_state': []}
    for name, values in heard.items():
        watcher.create_subscription(
            JointState, f'/wrist/extras/{name}',
            lambda msg, values=values: values.append(np.array(msg.position)), STREAM_SUB)
    with spinning(executor, sim, watcher):
        wait_until(lambda: all(heard.values()), 10.0, 'both extras streams')
        expected = sim_extras(sim.arm.state, heard, SEED)  # no command: step 0 still
    for name, values in heard.items():
        np.testing.assert_allclose(values[-1], expected[name], atol=1e-6)
    assert heard['perceived_state'][-1][0::4].sum() >= 1  # the camera sees something


def test_an_extras_stream_the_simulator_lacks_is_refused(ros_context: Context) -> None:
    with pytest.raises(SimError, match="extras must be distinct names of"):
        SimRobotNode(context=ros_context, parameter_overrides=[
            Parameter('extras', value=['sim_state', 'object_poses'])])
