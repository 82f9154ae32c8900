"""Paced mode: the simulated operators' worlds wait for the trainer (docs/demo.md, *Paced*).

On a CPU the online trainer makes a few steps per second beside the phones and the nodes,
so during a round of instant PI the policy the operators follow barely changes: "instant"
cannot matter there, although a GPU trainer would have made hundreds of steps. In paced
mode the simulated world stands in for that GPU: before each step an operator would take
following the policy, and before a correction's take begins, its phone holds still
(streaming still frames, outside any take)
until the trainer has made ``rate`` steps per second of collection so far. The trainer's
step comes from its own ``/trainer/status``, as the fleet dashboard shows it.

Collection time counts the operators' control steps (following the policy or correcting),
averaged over the phones collecting at once, from the trainer's first training step on
(before it there are no corrections to train on); once the trainer has finished its last
step, or has not moved for ``stall_s`` (it is stuck: a warning says so), nothing waits any
more.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

from robopocket_ros.sim.errors import SimError

LOG = logging.getLogger(__name__)
TRAINING_STATES = ('training', 'yielding')
"""``/trainer/status`` states in which the trainer is making steps."""


@dataclass
class TrainerPace:
    """The shared pacing state of one round's phones."""

    rate: float
    """Training steps per second of collection to hold."""
    phones: int
    first_step: int | None = None
    """The trainer's step when it was first seen training."""
    step: int = 0
    state: str = 'starting'
    collected_s: float = 0.0
    """Collection seconds counted so far (per phone, from the trainer's first step on)."""
    waits: int = 0
    """Control steps' worth of holds the phones made waiting for the trainer."""
    stall_s: float = 30.0
    """A trainer whose step has not moved for this long is not waited for."""
    _moved_at: float = field(default_factory=time.monotonic)
    _stalled: bool = False

    def __post_init__(self) -> None:
        if not self.rate > 0 or self.phones < 1:
            raise SimError(f'paced mode needs a positive rate and ≥ 1 phone, got {self.rate} '
                           f'and {self.phones}')

    def trainer(self, step: int, state: str) -> None:
        """The trainer's latest status."""
        if self.first_step is None and state in TRAINING_STATES:
            self.first_step = step
        if step != self.step:
            self._moved_at = time.monotonic()
        self.step, self.state = step, state

    @property
    def trained(self) -> int:
        """Training steps since the trainer's first training step was seen."""
        return 0 if self.first_step is None else self.step - self.first_step

    def collected(self, seconds: float) -> None:
        """One phone spent ``seconds`` collecting (a control step following or correcting)."""
        if self.first_step is not None and self.state != 'finished':
            self.collected_s += seconds / self.phones

    def behind(self) -> bool:
        """Whether an operator must wait before its next step following the policy."""
        if self.first_step is None or self.state == 'finished' or self._stalled:
            return False
        if self.trained >= self.rate * self.collected_s:
            return False
        if time.monotonic() - self._moved_at > self.stall_s:
            LOG.warning('paced mode: the trainer has been at step %d (%s) for %.0f s; the '
                        'operators stop waiting for it', self.step, self.state, self.stall_s)
            self._stalled = True
            return False
        return True

    def waited(self) -> None:
        """A phone held one control step waiting."""
        self.waits += 1

    @property
    def stalled(self) -> bool:
        """Whether the operators stopped waiting because the trainer was stuck."""
        return self._stalled

    @property
    def achieved(self) -> float | None:
        """Training steps per second of collection so far (None before any collection)."""
        return self.trained / self.collected_s if self.collected_s > 0 else None
