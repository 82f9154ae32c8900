"""The paper's block-sorting score (appendix): 3 points per block, 9 in all.

Per block: 0 the gripper never came near it; 1 it approached the block but never grasped
it; 2 it grasped the block but the block did not end in its box; 3 the block ended in its
own box. Blocks sorted in the wrong order are scored by the longest increasing subsequence
(LIS) of the order in which they were sorted: each sorted block in that subsequence keeps
its 3 points, a sorted block outside it scores 0 (R-B-G gives 6, B-G-R gives 3).
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.world import N_BLOCKS, EpisodeRecord, SceneState

MAX_POINTS = 3 * N_BLOCKS


def longest_increasing_subsequence(sequence: Sequence[int]) -> int:
    """Length of the longest strictly increasing subsequence of ``sequence``."""
    tails: list[int] = []
    for value in sequence:
        pos = bisect.bisect_left(tails, value)
        if pos == len(tails):
            tails.append(value)
        else:
            tails[pos] = value
    return len(tails)


def score_points(partial: Sequence[int], sorted_order: Sequence[int]) -> int:
    """Points of an episode.

    ``partial[i]`` is block i's points if it was not sorted (0, 1 or 2); ``sorted_order``
    lists the sorted blocks (in their own box) in the order they were put there.
    """
    if len(partial) != N_BLOCKS or any(p not in (0, 1, 2) for p in partial):
        raise SimError(f'partial points must be {N_BLOCKS} values in 0..2, got {partial}')
    if len(set(sorted_order)) != len(sorted_order) or any(
            not 0 <= b < N_BLOCKS for b in sorted_order):
        raise SimError(f'sorted order must list distinct blocks 0..2, got {sorted_order}')
    unsorted = sum(p for i, p in enumerate(partial) if i not in sorted_order)
    return 3 * longest_increasing_subsequence(sorted_order) + unsorted


@dataclass(frozen=True)
class EpisodeScore:
    """Points (0..9), per-block points before the order rule, the sorting order and the
    box each block ended in (-1: none)."""

    points: int
    block_points: tuple[int, ...]
    sorted_order: tuple[int, ...]
    steps: int
    final_box: tuple[int, ...] = ()
    first_close: tuple[float, float] | None = None
    """Horizontal and vertical miss (m) of the first close (``EpisodeRecord.first_close``)."""

    @property
    def normalized(self) -> float:
        """Points / 9."""
        return self.points / MAX_POINTS

    @property
    def success(self) -> bool:
        """All 9 points: every block in its own box, in order."""
        return self.points == MAX_POINTS


def score_episode(record: EpisodeRecord, final: SceneState) -> EpisodeScore:
    """Score a finished episode from its record and its final scene."""
    partial = [2 if record.grasped[i] else 1 if record.approached[i] else 0
               for i in range(N_BLOCKS)]
    done = [i for i in range(N_BLOCKS)
            if final.in_own_box[i] and record.placed_step[i] >= 0]
    order = sorted(done, key=lambda i: record.placed_step[i])
    block_points = tuple(3 if i in done else partial[i] for i in range(N_BLOCKS))
    return EpisodeScore(points=score_points(partial, order), block_points=block_points,
                        sorted_order=tuple(order), steps=final.step,
                        final_box=tuple(int(b) for b in final.in_box),
                        first_close=record.first_close)


def first_close_summary(scores: Sequence[EpisodeScore], tolerance_m: float
                        ) -> dict[str, float | int]:
    """How far the first close of each episode missed its nearest block horizontally:
    median and 90th percentile (m), the share within ``tolerance_m`` and the episodes
    that closed at all."""
    misses = sorted(s.first_close[0] for s in scores if s.first_close is not None)
    if not misses:
        return {'episodes': 0}
    return {'episodes': len(misses), 'median_m': float(np.median(misses)),
            'p90_m': float(np.percentile(misses, 90)),
            'within_tolerance': sum(m <= tolerance_m for m in misses) / len(misses)}


STAGES = ('not_reached', 'not_grasped', 'not_placed', 'wrong_box', 'out_of_order', 'sorted')
"""Where each block's episode ended, in task order (see :func:`block_stages`)."""


def block_stages(score: EpisodeScore) -> list[str]:
    """Each block's furthest stage: ``not_reached`` (0 points: never approached),
    ``not_grasped`` (approached, never grasped), ``not_placed`` (grasped, ended outside
    every box), ``wrong_box`` (grasped, ended in another block's box), ``out_of_order``
    (in its own box, but scored 0 by the order rule), ``sorted`` (its 3 points)."""
    kept = longest_in_order(score.sorted_order)
    stages = []
    for block, points in enumerate(score.block_points):
        if points == 3:
            stages.append('sorted' if block in kept else 'out_of_order')
        elif points == 2:
            box = score.final_box[block] if score.final_box else -1
            stages.append('wrong_box' if box >= 0 else 'not_placed')
        else:
            stages.append(STAGES[points])
    return stages


def longest_in_order(order: Sequence[int]) -> set[int]:
    """The blocks of one longest increasing subsequence of ``order`` (those that keep
    their points under the order rule)."""
    chains: list[list[int]] = [[]]
    for value in order:
        longest: list[int] = []
        for chain in chains:
            if (not chain or chain[-1] < value) and len(chain) > len(longest):
                longest = chain
        chains.append([*longest, value])
    lengths = [len(chain) for chain in chains]
    return set(chains[lengths.index(max(lengths))])
