"""Episode events: the JSON that travels on ``/<device>/episode`` (docs/topics.md).

The bridge emits one per phone ``episode`` message, plus ``abort`` when a phone vanishes
mid-episode (the writer keeps what it has and marks it ``incomplete``). A phone that is one
arm of a rig (``rig`` set, ``arm`` left or right) names the rig's other arm in ``partner``:
the writer records both arms as one take (docs/rigs.md).
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal, get_args

from robopocket_ros.domain.errors import EventError
from robopocket_ros.util.json_text import parse_object

PhoneAction = Literal['start', 'stop', 'discard']
"""What a phone asks for in a protocol v1 ``episode`` message."""
EpisodeAction = Literal[PhoneAction, 'abort']
"""An episode transition: the phone's actions, and ``abort`` when a phone vanishes."""
EpisodeKind = Literal['demo', 'correction']
"""A demonstration, or a correction recorded while a policy runs."""
Arm = Literal['single', 'left', 'right']
"""Which arm of a rig a phone is (``single``: no rig)."""
Outcome = Literal['success', 'failure']
"""How a take ended, as the person who recorded it labels it (optional)."""
PHONE_ACTIONS: tuple[PhoneAction, ...] = get_args(PhoneAction)
ACTIONS: tuple[EpisodeAction, ...] = get_args(EpisodeAction)
KINDS: tuple[EpisodeKind, ...] = get_args(EpisodeKind)
ARMS: tuple[Arm, ...] = get_args(Arm)
OUTCOMES: tuple[Outcome, ...] = get_args(Outcome)
TAG_PATTERN = re.compile(r'[A-Za-z0-9][A-Za-z0-9_.:-]{0,63}')
"""A label tag: 1 to 64 letters, digits, ``_ . : -``, starting with a letter or digit."""
MAX_TAGS = 16
"""Tags one episode may carry."""


def check_outcome(outcome: object) -> Outcome | None:
    """``outcome`` if it is None or one of OUTCOMES, else raise EventError."""
    for option in OUTCOMES:
        if outcome == option:
            return option
    if outcome is None:
        return None
    raise EventError(f'outcome {outcome!r} is not one of {list(OUTCOMES)}')


def check_tags(tags: object) -> tuple[str, ...]:
    """``tags`` (a list or tuple of strings) as a tuple without repeats, in order; raises
    EventError unless every tag matches TAG_PATTERN and there are at most MAX_TAGS."""
    if not isinstance(tags, (list, tuple)):
        raise EventError(f'tags must be a list of strings, got {type(tags).__name__}')
    for tag in tags:
        if not isinstance(tag, str) or not TAG_PATTERN.fullmatch(tag):
            raise EventError(f'tag {tag!r} must be 1 to 64 characters matching '
                             '[A-Za-z0-9][A-Za-z0-9_.:-]*')
    unique = tuple(dict.fromkeys(tags))
    if len(unique) > MAX_TAGS:
        raise EventError(f'{len(unique)} tags, at most {MAX_TAGS} allowed')
    return unique


@dataclass(frozen=True)
class EpisodeEvent:
    """One episode transition of one device, with the session metadata the writer records."""

    action: EpisodeAction
    episode: str
    device: str
    stamp_ns: int
    kind: EpisodeKind = 'demo'
    task: str = ''
    scene: str = ''
    user: str = ''
    rig: str = ''
    arm: Arm = 'single'
    model_version: str | None = None
    reason: str = ''
    frames: int | None = None
    """On stop, discard and abort: how many frames of the take the bridge published (the
    writer saves an episode that recorded fewer as incomplete); None from other sources."""
    outcome: Outcome | None = None
    """On stop: the phone's label of how the take ended (None: not labelled)."""
    tags: tuple[str, ...] = ()
    """On stop: the phone's tags for the take."""
    partner: str = ''
    """A rig arm's event: the device of the rig's other arm with a live session on the
    bridge ('' when none is connected)."""
    partner_frames: int | None = None
    """On stop, discard and abort of a rig take: how many frames of it the bridge published
    for ``partner`` (None when the partner is not in the take, or from other sources)."""

    @property
    def rig_arm(self) -> bool:
        """Whether the device is one arm of a two-arm rig (its takes record both arms)."""
        return bool(self.rig) and self.arm != 'single'

    def to_json(self) -> str:
        """Compact JSON for a std_msgs/String."""
        return json.dumps(asdict(self), separators=(',', ':'))

    @classmethod
    def from_json(cls, text: str) -> EpisodeEvent:
        """Parse and check an event; raises EventError with the offending field."""
        raw = parse_object(text, 'episode event', EventError)
        known = {f.name for f in fields(cls)}
        data: dict[str, Any] = {k: v for k, v in raw.items() if k in known}
        for key in ('action', 'episode', 'device', 'stamp_ns'):
            if key not in data:
                raise EventError(f'episode event lacks {key!r}')
        if data['action'] not in ACTIONS:
            raise EventError(f"episode action {data['action']!r} not in {ACTIONS}")
        if data.get('kind', 'demo') not in KINDS:
            raise EventError(f"episode kind {data['kind']!r} not in {KINDS}")
        if data.get('arm', 'single') not in ARMS:
            raise EventError(f"episode arm {data['arm']!r} not in {ARMS}")
        if not isinstance(data['stamp_ns'], int):
            raise EventError('episode stamp_ns must be an integer')
        for key in ('frames', 'partner_frames'):
            count = data.get(key)
            if count is not None and (not isinstance(count, int) or isinstance(count, bool)
                                      or count < 0):
                raise EventError(f'episode {key} must be a non-negative integer, got '
                                 f'{count!r}')
        if not isinstance(data.get('partner', ''), str):
            raise EventError('episode partner must be a device name')
        data['outcome'] = check_outcome(data.get('outcome'))
        data['tags'] = check_tags(data.get('tags', ()))
        return cls(**data)
