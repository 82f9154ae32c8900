"""The rig pairing rule: which right-arm frame goes with a left-arm frame.

Both phones' frames are stamped in the server clock by the bridge; a left frame pairs with
the right frame nearest to it in stamp (a tie takes the earlier), and a pair further apart
than ``RIG_PAIR_SLACK_NS`` is no pair. Training (``dataset.reading.pairing``) and the live
rig query (``inference.rig``) both pair by this rule, so a live query sees the pair a bag
of the same frames trains on.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from robopocket_ros.wire.errors import WireError

IntArray = npt.NDArray[np.int64]
RIG_PAIR_SLACK_NS = 50_000_000
"""Two frames farther apart than this in stamp are no pair a bimanual policy trains on
(the validator's pairing window, docs/validator.md, *Two-arm rigs*)."""


def nearest_indices(left_ns: npt.ArrayLike, right_ns: npt.ArrayLike) -> IntArray:
    """For each left stamp, the index of the nearest of the ``right_ns`` (sorted ascending;
    a tie takes the earlier one)."""
    left = np.asarray(left_ns, dtype=np.int64)
    right = np.asarray(right_ns, dtype=np.int64)
    if not len(right):
        raise WireError('no right frames to pair with')
    after = np.clip(np.searchsorted(right, left), 0, len(right) - 1)
    before = np.clip(after - 1, 0, len(right) - 1)
    nearer = np.abs(right[before] - left) <= np.abs(right[after] - left)
    return np.where(nearer, before, after)
