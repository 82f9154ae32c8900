"""Hypothesis strategies shared by the geometry and message adapter tests."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from hypothesis import strategies as st

from robopocket_ros.geometry import matrix_from_pose7

finite = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False, allow_infinity=False)
"""A coordinate in metres."""

unit = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False, allow_infinity=False)


@st.composite
def quaternions(draw: st.DrawFn) -> npt.NDArray[np.float64]:
    """A unit quaternion (x, y, z, w), drawn away from zero norm before normalising."""
    q = np.array([draw(unit) for _ in range(4)])
    norm = float(np.linalg.norm(q))
    if norm < 0.1:
        q = np.array([0.0, 0.0, 0.0, 1.0])
        norm = 1.0
    return q / norm


@st.composite
def poses(draw: st.DrawFn) -> npt.NDArray[np.float64]:
    """A rigid 4×4 pose."""
    position = [draw(finite) for _ in range(3)]
    return matrix_from_pose7([*position, *draw(quaternions())])


@st.composite
def pose_batches(draw: st.DrawFn, min_size: int = 1, max_size: int = 8
                 ) -> npt.NDArray[np.float64]:
    """(N, 4, 4) rigid poses."""
    return np.stack(draw(st.lists(poses(), min_size=min_size, max_size=max_size)))

stamps = st.integers(min_value=0, max_value=(2**31 - 1) * 10**9 + 999_999_999)
"""Stamps in integer nanoseconds that builtin_interfaces/Time can hold."""
