"""Two-arm rigs: capsule distances, the check between the arms, the rig's robot description,
and the validator node pairing the two devices of a rig through DDS."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from conftest import spin_until
from geometry_msgs.msg import TransformStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from test_validator_node import FakeBridge

from robopocket_ros.domain.events import Arm, EpisodeEvent
from robopocket_ros.domain.verdict import Level, Verdict, add_check
from robopocket_ros.geometry import matrix_to_pose7
from robopocket_ros.kinematics import FeasibilityConfig, KinematicsError, RobotModel
from robopocket_ros.kinematics.capsules import ArmCapsules, segment_distances
from robopocket_ros.kinematics.links import RobotLinks
from robopocket_ros.kinematics.rig_urdf import rig_urdf
from robopocket_ros.msg_adapters.events import event_to_msg
from robopocket_ros.msg_adapters.pose import pose_stamped_to_msg
from robopocket_ros.msg_adapters.transform import transform_stamped_to_msg
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, STREAM_SUB
from robopocket_ros.nodes.validator import ValidatorNode
from robopocket_ros.util.paths import config_file
from robopocket_ros.validator.defaults import RIZON4_HOME
from robopocket_ros.validator.device import DeviceValidator
from robopocket_ros.validator.two_arm import (
    ARM_DISTANCE,
    ARMS_TOO_CLOSE,
    RIZON4_CAPSULES,
    ArmSample,
    RigCheck,
    RigCheckConfig,
    clearance,
)
from robopocket_ros.wire import topics
from robopocket_ros.wire.decode import pose_of

DT_NS = 16_666_667
T0_NS = 7_000_000_000
GRIPPER_RADIUS = RIZON4_CAPSULES['flange']


@pytest.fixture(scope='module')
def model() -> RobotModel:
    return RobotModel(config_file('rizon4_robotiq.urdf'))


def base_at(y: float, x: float = 0.0) -> np.ndarray:
    base = np.eye(4)
    base[:2, 3] = [x, y]
    return base


def tcp_at(model: RobotModel, position: tuple[float, float, float]) -> np.ndarray:
    """A TCP pose with the home orientation (gripper pointing down) at ``position``."""
    pose = model.fk(np.array(RIZON4_HOME))
    pose[:3, 3] = position
    return pose


def validator(model: RobotModel, device: str, base: np.ndarray) -> DeviceValidator:
    return DeviceValidator(device, model, feasibility=FeasibilityConfig(seed=RIZON4_HOME),
                           robot_base=base)


# Capsule distances ---------------------------------------------------------------------

SEGMENT_CASES = [
    # (a0, a1, b0, b1, distance) worked out by hand
    ((0, 0, 0), (1, 0, 0), (0.5, -1, 1), (0.5, 1, 1), 1.0),          # skew, crossing
    ((-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), 0.0),             # intersecting
    ((0, 0, 0), (2, 0, 0), (1, 1, 0), (3, 1, 0), 1.0),               # parallel, overlapping
    ((0, 0, 0), (1, 0, 0), (3, 0, 0), (4, 0, 0), 2.0),               # collinear, apart
    ((0, 0, 0), (1, 0, 0), (2, 1, 0), (2, 3, 0), math.sqrt(2)),      # both ends clamped
    ((0, 0, 0), (1, 0, 0), (3, 2, 0), (5, 2, 0), math.sqrt(8)),      # parallel, apart
    ((0, 1, 0), (0, 1, 0), (-1, 0, 0), (1, 0, 0), 1.0),              # point and segment
    ((0, 0, 0), (1, 0, 0), (2, 0, 0), (2, 0, 0), 1.0),               # segment and point
    ((0, 0, 0), (0, 0, 0), (3, 4, 0), (3, 4, 0), 5.0),               # two points
    ((0, 0, 0), (0, 0, 2), (1, 0, 1), (1, 0, 3), 1.0),               # parallel, offset
]


def test_segment_distances_match_hand_computed_cases() -> None:
    a0, a1, b0, b1 = (np.array([case[k] for case in SEGMENT_CASES], dtype=float)
                      for k in range(4))
    expected = [case[4] for case in SEGMENT_CASES]
    every_pair = segment_distances(a0, a1, b0, b1)
    assert every_pair.shape == (len(SEGMENT_CASES), len(SEGMENT_CASES))
    assert np.diag(every_pair) == pytest.approx(expected, abs=1e-12)
    # The distance does not depend on which set a segment is in, nor on its direction.
    assert segment_distances(b0, b1, a0, a1) == pytest.approx(every_pair.T, abs=1e-12)
    assert segment_distances(a1, a0, b1, b0) == pytest.approx(every_pair, abs=1e-12)


def test_segment_distances_agree_with_dense_sampling() -> None:
    rng = np.random.default_rng(3)
    a0, a1, b0, b1 = (rng.uniform(-1, 1, (6, 3)) for _ in range(4))
    distances = segment_distances(a0, a1, b0, b1)
    s = np.linspace(0.0, 1.0, 801)[:, None]
    for i in range(6):
        on_a = a0[i] + s * (a1[i] - a0[i])
        for j in range(6):
            on_b = b0[j] + s * (b1[j] - b0[j])
            sampled = np.linalg.norm(on_a[:, None] - on_b[None], axis=-1).min()
            # Never above a sampled pair; below it by at most the sampling step.
            assert sampled - 0.01 <= distances[i, j] <= sampled + 1e-12


def test_arm_capsules_run_along_the_chain_to_the_tcp(model: RobotModel) -> None:
    capsules = ArmCapsules(model, RIZON4_CAPSULES, 0.05)
    assert capsules.links == ('base_link', 'link1', 'link2', 'link3', 'link4', 'link5',
                              'link6', 'link7', 'flange')
    assert capsules.radii.tolist() == list(RIZON4_CAPSULES.values())
    base = base_at(0.4, 1.0)
    q = np.array(RIZON4_HOME)
    points = capsules.points(q, base)
    assert points.shape == (10, 3)
    assert points[0] == pytest.approx([1.0, 0.4, 0.0])
    assert points[-1] == pytest.approx((base @ model.fk(q))[:3, 3])
    assert points[1] == pytest.approx([1.0, 0.4, 0.155])      # joint1 above the base
    with pytest.raises(KinematicsError, match='not links of the chain'):
        ArmCapsules(model, {'link9': 0.1}, 0.05)


# The check between the arms ------------------------------------------------------------

def rig(model: RobotModel, config: RigCheckConfig | None = None) -> RigCheck:
    """A rig of two phones whose worlds are aligned as one."""
    pairing = RigCheck(model, config)
    assert pairing.assign('left_phone', 'bench', 'left') == {'bench'}
    assert pairing.assign('right_phone', 'bench', 'right') == {'bench'}
    pairing.align('bench', 'left_phone', 'right_phone', np.eye(4))
    return pairing


def check_pair(model: RobotModel, pairing: RigCheck, bases: tuple[np.ndarray, np.ndarray],
               tcps: tuple[np.ndarray, np.ndarray], frames: int = 3) -> list[Verdict]:
    """Both arms' frames, left then right at each stamp; the verdicts with the rig check."""
    arms = [('left_phone', validator(model, 'left_phone', bases[0]), bases[0], tcps[0]),
            ('right_phone', validator(model, 'right_phone', bases[1]), bases[1], tcps[1])]
    out = []
    for k in range(frames):
        for device, single, base, tcp in arms:
            verdict = single.check(tcp, T0_NS + k * DT_NS)
            part = pairing.check(device, verdict, tcp, base)
            out.append(verdict if part is None else add_check(verdict, part))
    return out


def test_arms_far_apart_are_not_flagged(model: RobotModel) -> None:
    pairing = rig(model)
    home = model.fk(np.array(RIZON4_HOME))
    verdicts = check_pair(model, pairing, (base_at(1.0), base_at(-1.0)),
                          (base_at(1.0) @ home, base_at(-1.0) @ home))
    assert [v.reasons for v in verdicts] == [()] * 6
    assert ARM_DISTANCE not in verdicts[0].metrics         # the right arm had no frame yet
    # The two arms at home, 2 m apart: the closest parts are about 2 m apart too.
    assert all(1.5 < v.metrics[ARM_DISTANCE] < 2.0 for v in verdicts[1:])


def test_arms_reaching_the_same_point_are_flagged_with_the_distance(
        model: RobotModel) -> None:
    pairing = rig(model)
    bases = (base_at(0.15), base_at(-0.15))           # 0.3 m apart
    point = tcp_at(model, (0.45, 0.0, 0.25))          # reachable by both
    verdicts = check_pair(model, pairing, bases, (point, point))
    assert verdicts[0].reasons == ()                  # nothing to pair with yet
    for verdict in verdicts[1:]:
        assert verdict.reasons == (ARMS_TOO_CLOSE,)
        assert not verdict.valid and verdict.level == Level.ERROR
        assert verdict.joints is not None             # the IK solution is still there
        # The TCPs coincide: the two gripper capsules overlap by both radii.
        assert verdict.metrics[ARM_DISTANCE] == pytest.approx(-2 * GRIPPER_RADIUS, abs=1e-3)
    left = pairing.capsules.points(verdicts[-2].joints or (), bases[0])
    right = pairing.capsules.points(verdicts[-1].joints or (), bases[1])
    gap = clearance(pairing.capsules, ArmSample(0, left[-1], left),
                    ArmSample(0, right[-1], right))
    # Same TCP pose, so the wrists meet (the gripper capsules, and the links behind them).
    assert gap.distance == pytest.approx(verdicts[-1].metrics[ARM_DISTANCE])
    assert gap.links is not None and set(gap.links) <= {'link6', 'link7', 'flange'}


def test_bases_apart_with_the_tcps_apart_are_clear_by_the_bases(model: RobotModel) -> None:
    pairing = rig(model)
    bases = (base_at(0.15), base_at(-0.15))
    verdicts = check_pair(model, pairing, bases, (tcp_at(model, (0.45, 0.5, 0.25)),
                                                  tcp_at(model, (0.45, -0.5, 0.25))))
    assert [v.reasons for v in verdicts] == [()] * 6
    # The base capsules are the closest parts: 0.3 m less both base radii.
    clear = 0.3 - 2 * RIZON4_CAPSULES['base_link']
    assert [v.metrics[ARM_DISTANCE] for v in verdicts[1:]] == pytest.approx([clear] * 5)
    # The same with a larger margin: too close.
    tight = rig(model, RigCheckConfig(margin=0.2))
    assert all(ARMS_TOO_CLOSE in v.reasons for v in check_pair(
        model, tight, bases, (tcp_at(model, (0.45, 0.5, 0.25)),
                              tcp_at(model, (0.45, -0.5, 0.25))))[1:])


def test_close_tcps_are_flagged_without_a_solution(model: RobotModel) -> None:
    pairing = rig(model)
    # The left robot stands 3 m away: its TCP is out of its reach, no IK solution.
    bases = (base_at(0.0, 3.0), base_at(0.0))
    verdicts = check_pair(model, pairing, bases, (tcp_at(model, (0.45, 0.0, 0.25)),
                                                  tcp_at(model, (0.45, 0.03, 0.25))))
    assert verdicts[0].reasons == ('out_of_workspace',)
    assert verdicts[1].reasons == (ARMS_TOO_CLOSE,)
    assert verdicts[1].metrics[ARM_DISTANCE] == pytest.approx(0.03)   # TCP to TCP
    assert set(verdicts[2].reasons) == {'out_of_workspace', ARMS_TOO_CLOSE}


RIGHT_WORLD_IN_LEFT = np.array([[0.0, -1.0, 0.0, 2.0], [1.0, 0.0, 0.0, 1.0],
                                [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
"""A world alignment: the right phone's world turned 90° about z and moved."""


def test_the_right_arm_is_checked_in_the_left_world_through_the_alignment(
        model: RobotModel) -> None:
    pairing = RigCheck(model)
    pairing.assign('left_phone', 'bench', 'left')
    pairing.assign('right_phone', 'bench', 'right')
    # The collision of the test above, the right arm's poses given in its own world.
    own = np.linalg.inv(RIGHT_WORLD_IN_LEFT)
    point = tcp_at(model, (0.45, 0.0, 0.25))
    bases = (base_at(0.15), own @ base_at(-0.15))
    tcps = (point, own @ point)
    assert [v.reasons for v in check_pair(model, pairing, bases, tcps)] == [()] * 6
    assert pairing.world_of('right_phone') is None            # not aligned: not checked
    pairing.align('bench', 'left_phone', 'other_phone', RIGHT_WORLD_IN_LEFT)
    assert pairing.world_of('right_phone') is None            # another pair's alignment
    pairing.align('bench', 'left_phone', 'right_phone', RIGHT_WORLD_IN_LEFT)
    assert pairing.world_of('left_phone') == pytest.approx(np.eye(4))
    verdicts = check_pair(model, pairing, bases, tcps)
    assert all(v.reasons == (ARMS_TOO_CLOSE,) for v in verdicts[1:])
    assert verdicts[-1].metrics[ARM_DISTANCE] == pytest.approx(-2 * GRIPPER_RADIUS, abs=1e-3)
    # Taken as one world without the alignment, the same frames are far apart.
    shared = RigCheck(model, RigCheckConfig(assume_shared_world=True))
    shared.assign('left_phone', 'bench', 'left')
    shared.assign('right_phone', 'bench', 'right')
    assert all(ARMS_TOO_CLOSE not in v.reasons
               for v in check_pair(model, shared, bases, tcps))


def test_frames_pair_only_within_the_window_and_only_in_a_rig(model: RobotModel) -> None:
    pairing = rig(model)
    point = tcp_at(model, (0.45, 0.0, 0.25))
    left = validator(model, 'left_phone', base_at(0.15))
    right = validator(model, 'right_phone', base_at(-0.15))
    first = left.check(point, T0_NS)
    assert pairing.check('left_phone', first, point, base_at(0.15)) is None
    late = right.check(point, T0_NS + 60_000_000)             # 60 ms later: unpaired
    assert pairing.check('right_phone', late, point, base_at(-0.15)) is None
    near = left.check(point, T0_NS + 20_000_000)              # 40 ms before the right's
    part = pairing.check('left_phone', near, point, base_at(0.15))
    assert part is not None and part.reasons == (ARMS_TOO_CLOSE,)
    # A third phone taking the right arm replaces the first; a single phone is in no rig.
    assert pairing.assign('spare', 'bench', 'right') == {'bench'}
    assert pairing.rigs == {'bench': {'left': 'left_phone', 'right': 'spare'}}
    assert pairing.rig_of('right_phone') is None
    assert pairing.assign('left_phone', '', 'single') == {'bench'}
    assert pairing.check('left_phone', left.check(point, T0_NS + DT_NS), point,
                         base_at(0.15)) is None
    with pytest.raises(KinematicsError, match='one radius per link'):
        RigCheckConfig(capsule_links=('link1',), capsule_radii=())


# The rig's robot description -----------------------------------------------------------

def test_rig_urdf_holds_both_arms_at_their_bases(model: RobotModel) -> None:
    left, right = base_at(0.15), base_at(-0.15)
    right[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]   # turned 90°
    text = rig_urdf(config_file('rizon4_robotiq.urdf').read_text(),
                    {'left/': left, 'right/': right}, 'rig_bench')
    links = RobotLinks(text)
    assert links.root == 'world'
    assert links.joint_names == {f'{arm}/joint{i}' for arm in ('left', 'right')
                                 for i in range(1, 8)}
    mounts = dict(zip(links.fixed, links.fixed_poses.tolist(), strict=True))
    assert mounts[('world', 'left/base_link')] == pytest.approx(matrix_to_pose7(left).tolist())
    assert mounts[('world', 'right/base_link')] == pytest.approx(
        matrix_to_pose7(right).tolist())
    assert ('left/flange', 'left/tcp') in links.fixed
    assert ('right/link6', 'right/link7') in links.moving
    with pytest.raises(KinematicsError, match='not XML'):
        rig_urdf('<robot', {'left/': left}, 'broken')


# The node ------------------------------------------------------------------------------

LEFT, RIGHT, SOLO = 'bench_left', 'bench_right', 'solo'


@pytest.fixture
def validator_node(ros_context: Context) -> Iterator[ValidatorNode]:
    node = ValidatorNode(context=ros_context, parameter_overrides=[
        Parameter('devices', value=[LEFT, RIGHT, SOLO])])
    yield node
    node.destroy_node()


def send_frames(executor: SingleThreadedExecutor, bridge: FakeBridge,
                poses: dict[str, np.ndarray], start_ns: int, frames: int) -> list[int]:
    """``frames`` frames per device, each device at its fixed pose, sent in lockstep until
    all are answered; their stamps."""
    before = {d: len(bridge.verdicts[d]) for d in poses}
    stamps: list[int] = []

    def step() -> bool:
        if len(stamps) < frames and bridge.ready(*poses):
            stamps.append(start_ns + len(stamps) * DT_NS)
            for device, pose in poses.items():
                bridge.send(device, pose, stamps[-1])
        return len(stamps) == frames and all(
            len(bridge.verdicts[d]) - before[d] == frames for d in poses)

    spin_until(executor, step, timeout=30.0, what=f'{frames} frames of {list(poses)} answered')
    return stamps


def start_event(device: str, arm: Arm, rig: str = 'bench') -> String:
    return event_to_msg(EpisodeEvent(action='start', episode=f'e-{device}', device=device,
                                     stamp_ns=T0_NS, rig=rig, arm=arm))


def test_node_pairs_the_arms_of_a_rig_and_leaves_a_single_phone_alone(
        ros_context: Context, executor: SingleThreadedExecutor, model: RobotModel,
        validator_node: ValidatorNode) -> None:
    bridge = FakeBridge(ros_context, [LEFT, RIGHT, SOLO])
    episodes = {d: bridge.node.create_publisher(
        String, topics.device_topic(d, topics.EPISODE), EVENTS) for d in (LEFT, RIGHT, SOLO)}
    listener = Node('rig_listener', context=ros_context)
    descriptions: dict[str, list[str]] = {'rig': [], 'single': []}
    rig_joints: list[list[str]] = []
    listener.create_subscription(
        String, topics.rig_topic('bench', topics.RIG_ROBOT_DESCRIPTION),
        lambda msg: descriptions['rig'].append(msg.data), LATCHED)
    listener.create_subscription(String, topics.ROBOT_DESCRIPTION,
                                 lambda msg: descriptions['single'].append(msg.data), LATCHED)
    listener.create_subscription(
        JointState, topics.rig_topic('bench', topics.RIG_JOINT_STATES),
        lambda msg: rig_joints.append(list(msg.name)), STREAM_SUB)
    # The right phone's poses are in its own world: RIGHT_WORLD_IN_LEFT maps them.
    own = {LEFT: np.eye(4), RIGHT: np.linalg.inv(RIGHT_WORLD_IN_LEFT), SOLO: np.eye(4)}
    bases = {LEFT: base_at(0.15), RIGHT: base_at(-0.15)}
    for device, base in bases.items():
        bridge.bases[device].publish(pose_stamped_to_msg(own[device] @ base, T0_NS, 'world'))
    aligner = bridge.node.create_publisher(
        TransformStamped, topics.rig_topic('bench', topics.RIG_RIGHT_IN_LEFT), LATCHED)
    aligner.publish(transform_stamped_to_msg(RIGHT_WORLD_IN_LEFT, T0_NS,
                                             topics.device_world_frame(LEFT),
                                             topics.device_world_frame(RIGHT)))
    for node in (validator_node, bridge.node, listener):
        executor.add_node(node)

    spin_until(executor, lambda: all(p.get_subscription_count() for p in episodes.values()),
               what='the validator subscribing to the episode events')
    calls = 0

    def paired() -> bool:
        nonlocal calls
        if calls % 25 == 0:          # again now and then: an event may beat the matching
            episodes[LEFT].publish(start_event(LEFT, 'left'))
            episodes[RIGHT].publish(start_event(RIGHT, 'right'))
            episodes[SOLO].publish(start_event(SOLO, 'single', rig=''))
        calls += 1
        return validator_node.rigs == {'bench': {'left': LEFT, 'right': RIGHT}}

    spin_until(executor, paired, what='the rig paired')
    def placed() -> bool:
        """Both arms of the latest rig description where their phones put them."""
        if not descriptions['rig']:
            return False
        links = RobotLinks(descriptions['rig'][-1])
        mounts = dict(zip(links.fixed, links.fixed_poses, strict=True))
        return all(np.allclose(mounts.get(('world', f'{arm}/base_link'), np.zeros(7)),
                               matrix_to_pose7(bases[device])) for arm, device in
                   (('left', LEFT), ('right', RIGHT)))

    spin_until(executor, placed, what='both arms placed in the left world')

    frames = 12
    sent: list[tuple[np.ndarray, int]] = []
    for p, (left_tcp, right_tcp) in enumerate((((0.45, 0.5, 0.25), (0.45, -0.5, 0.25)),  # safe
                                               ((0.45, 0.0, 0.25), (0.45, 0.0, 0.25)))):  # hit
        poses = {LEFT: tcp_at(model, left_tcp), RIGHT: own[RIGHT] @ tcp_at(model, right_tcp),
                 SOLO: tcp_at(model, left_tcp)}
        stamps = send_frames(executor, bridge, poses, T0_NS + p * 1_000_000_000, frames)
        sent += [(poses[SOLO], stamp) for stamp in stamps]      # 1 s between the phases

    for device in (LEFT, RIGHT):
        got = bridge.verdicts[device]
        safe, collide = got[1:frames], got[frames + 1:]   # each phase's first may be unpaired
        assert all(ARMS_TOO_CLOSE not in v.reasons and v.metrics[ARM_DISTANCE] > 0.05
                   for v in safe), [(v.reasons, v.metrics.get(ARM_DISTANCE)) for v in safe]
        assert all(ARMS_TOO_CLOSE in v.reasons and not v.valid
                   and v.metrics[ARM_DISTANCE] < 0.05 for v in collide)
    spin_until(executor, lambda: len(rig_joints) >= 4, what='the rig joint states')
    assert all(n[0] in ('left/joint1', 'right/joint1') for n in rig_joints)

    # The single phone: exactly the verdicts of a plain DeviceValidator on its frames.
    alone = validator(model, SOLO, np.eye(4))
    expected = [alone.check(pose_of(pose_stamped_to_msg(pose, stamp, 'world'))[0], stamp,
                            'normal', 300, 0.04) for pose, stamp in sent]
    got = bridge.verdicts[SOLO]
    assert [(v.stamp_ns, v.reasons, dict(v.metrics)) for v in got] == [
        (v.stamp_ns, v.reasons, dict(v.metrics)) for v in expected]
    assert all(ARM_DISTANCE not in v.metrics for v in got)
    # The single-arm description stays the robot's own URDF.
    spin_until(executor, lambda: bool(descriptions['single']), what='/robot_description')
    assert descriptions['single'][-1] == config_file('rizon4_robotiq.urdf').read_text()
    listener.destroy_node()
    bridge.node.destroy_node()
