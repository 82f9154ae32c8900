"""Episode metadata: what the bag's ``custom_data`` and the index hold (docs/dataset.md)."""

from __future__ import annotations

import dataclasses
import json
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, get_args, get_origin, get_type_hints

from robopocket_ros.dataset.errors import DatasetError
from robopocket_ros.domain.events import ARMS, KINDS, OUTCOMES, Arm, EpisodeKind, Outcome

EpisodeStatus = Literal['complete', 'incomplete']
STATUSES: tuple[EpisodeStatus, ...] = get_args(EpisodeStatus)
RigWorlds = Literal['none', 'recorded']
"""Whether a rig episode recorded its world alignment (``recorded``) or assumes one shared
world for both arms (``none``)."""
RIG_WORLDS: tuple[RigWorlds, ...] = get_args(RigWorlds)
FORMAT_VERSION = 1
"""Version of the robopocket episode layout written into every bag's ``custom_data``."""

_PREFIX = 'robopocket.'
_ID_PATTERN = re.compile(r'[A-Za-z0-9][A-Za-z0-9_.-]*')


def check_episode_id(episode_id: str) -> str:
    """Return ``episode_id`` if it is a safe directory name, else raise DatasetError."""
    if not _ID_PATTERN.fullmatch(episode_id) or len(episode_id) > 200:
        raise DatasetError(
            f'episode id {episode_id!r} is not a safe directory name '
            '(letters, digits, "_", ".", "-"; at most 200 characters)'
        )
    return episode_id


def make_episode_id(device: str, start_ns: int, client_episode: str) -> str:
    """A directory name that sorts by start time (to the millisecond):
    ``<UTC start>_<device>_<client id prefix>``.

    E.g. ``20261212T220301.042_pocket_left_3f2a9c1e`` for client episode ``3f2a9c1e-...``.
    """
    seconds, rest = divmod(start_ns, 1_000_000_000)
    when = time.strftime('%Y%m%dT%H%M%S', time.gmtime(seconds)) + f'.{rest // 1_000_000:03d}'
    tail = re.sub(r'[^A-Za-z0-9]', '', client_episode)[:8] or 'episode'
    return check_episode_id(f'{when}_{device}_{tail}')


@dataclass(frozen=True)
class EpisodeMeta:
    """Metadata of one episode: who recorded what, how it ended, how many frames were valid.

    ``frames`` counts the recorded ``tcp_pose`` messages (one per phone frame);
    ``checked_frames`` those with a validator verdict and ``invalid_frames`` those judged
    invalid. ``devices`` lists every device recorded in the bag (one, or both arms of a rig).
    ``alignment`` is a rig episode's: whether the bag holds the rig's world alignment; None
    for one device (and for rig episodes recorded before the field existed).
    """

    episode_id: str
    device: str
    start_ns: int
    client_episode: str = ''
    devices: tuple[str, ...] = ()
    rig: str = ''
    arm: Arm = 'single'
    user: str = ''
    task: str = ''
    scene: str = ''
    kind: EpisodeKind = 'demo'
    model_version: str | None = None
    status: str = 'incomplete'
    reason: str = ''
    stop_ns: int = 0
    frames: int = 0
    checked_frames: int = 0
    invalid_frames: int = 0
    invalid_reasons: Mapping[str, int] = field(default_factory=dict)
    message_count: int = 0
    outcome: Outcome | None = None
    tags: tuple[str, ...] = ()
    alignment: RigWorlds | None = None
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        check_episode_id(self.episode_id)
        if self.kind not in KINDS:
            raise DatasetError(f'episode kind {self.kind!r} not in {KINDS}')
        if self.arm not in ARMS:
            raise DatasetError(f'episode arm {self.arm!r} not in {ARMS}')
        if self.status not in STATUSES:
            raise DatasetError(f'episode status {self.status!r} not in {STATUSES}')
        if self.outcome is not None and self.outcome not in OUTCOMES:
            raise DatasetError(f'episode outcome {self.outcome!r} not in {OUTCOMES}')
        if self.alignment is not None and self.alignment not in RIG_WORLDS:
            raise DatasetError(f'episode alignment {self.alignment!r} not in {RIG_WORLDS}')
        if not self.devices:
            object.__setattr__(self, 'devices', (self.device,))

    @property
    def duration_s(self) -> float:
        """Seconds from start to stop (0 while recording)."""
        return max(0, self.stop_ns - self.start_ns) / 1e9

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (the index line, the ``/dataset/episodes`` announcement)."""
        data = dataclasses.asdict(self)
        data['devices'] = list(self.devices)
        data['tags'] = list(self.tags)
        data['invalid_reasons'] = dict(sorted(self.invalid_reasons.items()))
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EpisodeMeta:
        """Inverse of :meth:`to_dict`; unknown keys are ignored (newer writers may add some)."""
        known = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        for key in ('episode_id', 'device', 'start_ns'):
            if key not in values:
                raise DatasetError(f'episode metadata lacks {key!r}')
        values['devices'] = tuple(values.get('devices') or ())
        values['tags'] = tuple(values.get('tags') or ())
        values['invalid_reasons'] = dict(values.get('invalid_reasons') or {})
        try:
            return cls(**values)
        except TypeError as exc:
            raise DatasetError(f'bad episode metadata: {exc}') from exc

    def to_custom_data(self) -> dict[str, str]:
        """String key/value pairs for rosbag2 ``custom_data`` (``robopocket.<field>``): text
        fields as they are, numbers, lists and maps as JSON, None left out."""
        out: dict[str, str] = {}
        for key, value in self.to_dict().items():
            if value is None:
                continue  # an absent key reads back as None
            out[_PREFIX + key] = value if isinstance(value, str) else json.dumps(value)
        return out

    @classmethod
    def from_custom_data(cls, custom: Mapping[str, str]) -> EpisodeMeta:
        """Inverse of :meth:`to_custom_data`; raises DatasetError if it is not our bag."""
        hints = get_type_hints(cls)
        data: dict[str, Any] = {}
        for key, text in custom.items():
            if not key.startswith(_PREFIX):
                continue
            name = key[len(_PREFIX):]
            if name not in hints:
                continue
            if _is_text(hints[name]):
                data[name] = text
                continue
            try:
                data[name] = json.loads(text)
            except json.JSONDecodeError as exc:
                raise DatasetError(f'custom_data {key!r} is not JSON: {text!r}') from exc
        if not data:
            raise DatasetError('bag has no robopocket metadata in custom_data')
        return cls.from_dict(data)


def _is_text(hint: Any) -> bool:
    """Whether a field holds text (``str``, a Literal of strings, either ``| None``)."""
    if hint is str or get_origin(hint) is Literal:
        return True
    args = get_args(hint)
    return bool(args) and all(a is type(None) or _is_text(a) for a in args)
