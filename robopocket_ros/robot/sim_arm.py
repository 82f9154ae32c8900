"""The simulated block-sorting world driven as a joint-space arm (the ``sim_robot`` node).

The arm is kinematic: its joints are exactly where the trajectory follower puts them, and
the simulated gripper's TCP (world) is the robot base pose times the FK of those joints.
Each episode starts with the arm at the IK solution of the layout's TCP pose (solved from
the seed joints) and the gripper open; it ends when the task is solved or after
``max_steps`` control steps, and is scored with the paper's scoring.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from robopocket_ros.geometry import relative
from robopocket_ros.kinematics import IkConfig, RobotModel, solve_ik
from robopocket_ros.robot.errors import RobotError
from robopocket_ros.robot.follower import TrajectoryFollower
from robopocket_ros.sim import EpisodeScore, SceneState, SimConfig, World, score_episode
from robopocket_ros.wire.topics import GRIPPER_JOINT, GRIPPER_STROKE_M

FloatArray = npt.NDArray[np.float64]
START_TOLERANCE_M = 1e-3
"""The start joints must put the TCP this close to the layout's start pose."""


class SimArm:
    """One simulated arm and its world; ``arm`` and ``gripper`` follow joint trajectories."""

    def __init__(self, model: RobotModel, seed_joints: Sequence[float],
                 config: SimConfig | None = None, max_steps: int = 400) -> None:
        if max_steps < 1:
            raise RobotError(f'max_steps must be >= 1, got {max_steps}')
        self.model = model
        self.config = config or SimConfig()
        self.max_steps = max_steps
        self.base = self.config.robot_base_pose()
        self._seed = model.clip(np.asarray(seed_joints, dtype=np.float64) if len(seed_joints)
                                else np.zeros(model.nq))
        self.arm = TrajectoryFollower(model.joint_names, self._seed)
        self.gripper = TrajectoryFollower((GRIPPER_JOINT,), [GRIPPER_STROKE_M])
        self.world: World | None = None
        self.seed: int | None = None

    def reset(self, seed: int, now_ns: int) -> SceneState:
        """Start the episode of layout ``seed`` at ``now_ns``: arm at the start pose, gripper
        open, no trajectory."""
        world = World.from_seed(seed, self.config)
        target = relative(self.base, world.state.tcp)
        ik = solve_ik(self.model, target, self._seed, IkConfig(), 500)
        if ik.position_error > START_TOLERANCE_M:
            raise RobotError(f'layout {seed}: the arm cannot reach the start pose (IK residual '
                             f'{ik.position_error * 1e3:.1f} mm)')
        self.arm.reset(ik.q)
        self.gripper.reset([GRIPPER_STROKE_M])
        world.teleport(tcp=self.base @ ik.pose)
        self.world, self.seed = world, seed
        self._now_ns = now_ns
        return world.state

    @property
    def state(self) -> SceneState:
        """The scene now."""
        if self.world is None:
            raise RobotError('no episode: call reset first')
        return self.world.state

    @property
    def joints(self) -> FloatArray:
        """The arm's joint positions now."""
        return self.arm.sample(self._now_ns)

    def step(self, now_ns: int) -> SceneState:
        """Advance to ``now_ns`` (one control step): the TCP goes where the joints put it,
        the gripper takes the commanded width."""
        if self.world is None:
            raise RobotError('no episode: call reset first')
        self._now_ns = now_ns
        q = self.arm.sample(now_ns)
        width = float(self.gripper.sample(now_ns)[0])
        return self.world.step(self.base @ self.model.fk(q), width)

    @property
    def done(self) -> bool:
        """Whether the episode is over (solved, or out of steps)."""
        return self.state.solved or self.state.step >= self.max_steps

    def score(self) -> EpisodeScore:
        """The paper's score of the episode so far."""
        if self.world is None:
            raise RobotError('no episode: call reset first')
        return score_episode(self.world.record, self.world.state)
