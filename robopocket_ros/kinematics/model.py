"""A serial chain from a URDF (pinocchio): base frame → tip frame, FK and Jacobian."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from robopocket_ros.kinematics.errors import KinematicsError

FloatArray = npt.NDArray[np.float64]

VALIDATOR_TIP = 'robopocket_tip'
"""The name of the frame the model adds at ``tip_frame · tip_offset``."""


class RobotModel:
    """The kinematic chain from ``base_frame`` to ``tip_frame`` of a URDF.

    Joints that do not move the tip (fingers, a second arm) are locked at their neutral
    position. Poses and Jacobians are expressed in the base frame; the Jacobian is the
    6×n ``[linear; angular]`` velocity of the tip origin with base-frame axes.
    ``tip_offset`` (4×4) is appended to the tip frame, e.g. to move the TCP along the flange.
    One pinocchio Data is reused by every call: use a model from one thread at a time.
    """

    def __init__(self, urdf_path: str | Path, base_frame: str = 'base_link',
                 tip_frame: str = 'tcp', tip_offset: npt.ArrayLike | None = None) -> None:
        path = Path(urdf_path)
        if not path.is_file():
            raise KinematicsError(f'robot description {path} does not exist')
        try:
            full = pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError) as exc:
            raise KinematicsError(f'cannot load robot description {path}: {exc}') from exc
        for name in (base_frame, tip_frame):
            if not full.existFrame(name):
                frames = sorted({f.name for f in full.frames} - {'universe'})
                raise KinematicsError(f'frame {name!r} is not in {path.name}; it has {frames}')
        base_joint = full.frames[full.getFrameId(base_frame)].parentJoint
        if base_joint != 0:
            raise KinematicsError(
                f'base frame {base_frame!r} moves with joint {full.names[base_joint]!r}; '
                'choose a frame fixed to the robot root (e.g. base_link)')
        tip_joint = full.frames[full.getFrameId(tip_frame)].parentJoint
        chain = {j for j in full.supports[tip_joint] if j != 0}
        if not chain:
            raise KinematicsError(f'no joint moves tip frame {tip_frame!r} in {path.name}')
        lock = [j for j in range(1, full.njoints) if j not in chain]
        model = (pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full)
        if model.nq != model.nv:
            raise KinematicsError(
                f'{path.name}: the chain to {tip_frame!r} has continuous or multi-DoF joints '
                f'(nq={model.nq}, nv={model.nv}); only revolute and prismatic joints work')
        offset = np.eye(4) if tip_offset is None else np.asarray(tip_offset, dtype=np.float64)
        if offset.shape != (4, 4):
            raise KinematicsError(f'tip_offset must be a 4×4 matrix, got {offset.shape}')
        tip = model.frames[model.getFrameId(tip_frame)]
        self._tip_id = model.addFrame(pin.Frame(
            VALIDATOR_TIP, tip.parentJoint, model.getFrameId(tip_frame),
            tip.placement * pin.SE3(offset), pin.FrameType.OP_FRAME))
        self.model = model
        self.data = model.createData()
        self.urdf_path = path
        self.base_frame = base_frame
        self.tip_frame = tip_frame
        self.joint_names: tuple[str, ...] = tuple(model.names[1:])
        self.lower: FloatArray = np.array(model.lowerPositionLimit, dtype=np.float64)
        self.upper: FloatArray = np.array(model.upperPositionLimit, dtype=np.float64)
        self.velocity_limit: FloatArray = np.array(model.velocityLimit, dtype=np.float64)
        bad = [n for n, lo, hi in zip(self.joint_names, self.lower, self.upper, strict=True)
               if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi)]
        if bad:
            raise KinematicsError(f'{path.name}: joints {bad} have no finite position limits')
        pin.framesForwardKinematics(model, self.data, pin.neutral(model))
        root_base = self.data.oMf[model.getFrameId(base_frame)]
        self._base_inv = root_base.inverse()
        self._base_rot_t: FloatArray = np.array(root_base.rotation.T, dtype=np.float64)
        self._base_is_root = bool(np.allclose(root_base.homogeneous, np.eye(4), atol=1e-12))
        self.root_in_base: FloatArray = np.array(self._base_inv.homogeneous, dtype=np.float64)
        """The URDF root link's pose (4×4) in the base frame (identity when they coincide)."""

    @property
    def nq(self) -> int:
        """Number of joints in the chain."""
        return int(self.model.nq)

    def fk(self, q: npt.ArrayLike) -> FloatArray:
        """The tip pose (4×4) in the base frame at joint positions ``q``."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=np.float64))
        return np.array((self._base_inv * self.data.oMf[self._tip_id]).homogeneous)

    def fk_jacobian(self, q: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """The tip pose (4×4) and 6×n Jacobian, both in the base frame, at ``q``."""
        jac = pin.computeFrameJacobian(self.model, self.data, np.asarray(q, dtype=np.float64),
                                       self._tip_id, pin.LOCAL_WORLD_ALIGNED)
        placement = pin.updateFramePlacement(self.model, self.data, self._tip_id)
        if self._base_is_root:
            return placement.homogeneous, jac
        pose = np.array((self._base_inv * placement).homogeneous)
        rot_t = self._base_rot_t
        jac_base = np.empty_like(jac)
        jac_base[:3] = rot_t @ jac[:3]
        jac_base[3:] = rot_t @ jac[3:]
        return pose, jac_base

    def fixed_offset(self, frame: str) -> FloatArray:
        """The tip pose (4×4) in ``frame``, which must be rigidly attached to the tip."""
        if not self.model.existFrame(frame):
            raise KinematicsError(f'frame {frame!r} is not in the chain of {self.urdf_path.name}')
        fid = self.model.getFrameId(frame)
        if self.model.frames[fid].parentJoint != self.model.frames[self._tip_id].parentJoint:
            raise KinematicsError(
                f'frame {frame!r} is not rigidly attached to the tip frame {self.tip_frame!r}')
        pin.framesForwardKinematics(self.model, self.data, pin.neutral(self.model))
        return np.array((self.data.oMf[fid].inverse() * self.data.oMf[self._tip_id]).homogeneous)

    def clip(self, q: npt.ArrayLike) -> FloatArray:
        """``q`` clipped into the joint limits."""
        return np.clip(np.asarray(q, dtype=np.float64), self.lower, self.upper)
