"""The observation a set of episodes can give: what ``robopocket train`` trains on when no
config names one.

Read from each bag's ``metadata.yaml`` topic list (no message is decoded): the camera
images and the ``extras/<name>`` streams of the episode's device. Episodes with images
give an image policy (TCP pose, gripper width and the camera, the phone's observation);
episodes without give a state policy of TCP pose, gripper width and every extras stream
all of them recorded. A selection that mixes the two is refused, naming episodes of each.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

from robopocket_ros.dataset.catalogue.index import EpisodeRecord, read_bag_info
from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.training.errors import TrainingError
from robopocket_ros.wire.topics import EXTRAS_PREFIX, IMAGE

NAMED = 3
"""Episodes named in a message (then a count of the rest)."""


@dataclass(frozen=True)
class Carried:
    """What one episode recorded of its own device."""

    episode_id: str
    images: bool
    extras: frozenset[str]


def carried(record: EpisodeRecord) -> Carried:
    """The camera images and extras streams of ``record``'s device, from its bag metadata
    (a stream counts when it holds at least one message)."""
    _, info = read_bag_info(record.path / 'metadata.yaml')
    prefix = f'/{record.meta.device}/'
    topics = set()
    for entry in info.get('topics_with_message_count') or []:
        try:
            name, count = str(entry['topic_metadata']['name']), int(entry['message_count'])
        except (KeyError, TypeError, ValueError):
            continue
        if count > 0 and name.startswith(prefix):
            topics.add(name[len(prefix):])
    extras = frozenset(t[len(EXTRAS_PREFIX):] for t in topics if t.startswith(EXTRAS_PREFIX))
    return Carried(record.meta.episode_id, IMAGE in topics, extras)


def _named(ids: Sequence[str]) -> str:
    more = f' and {len(ids) - NAMED} more' if len(ids) > NAMED else ''
    return ', '.join(ids[:NAMED]) + more


def observation_of(records: Sequence[EpisodeRecord], base: ObservationSpec
                   ) -> tuple[ObservationSpec, str]:
    """The observation ``records`` can all give (``base``'s image size when they carry
    images) and one line saying what was chosen and why; raises TrainingError for a
    selection that mixes episodes with and without camera images."""
    if not records:
        raise TrainingError('no episodes to choose an observation from')
    found = [carried(r) for r in records]
    with_images = [c.episode_id for c in found if c.images]
    without = [c.episode_id for c in found if not c.images]
    if with_images and without:
        raise TrainingError(
            f'the episodes differ: {len(with_images)} carry camera images ({_named(with_images)}),'
            f' {len(without)} do not ({_named(without)}); select one sort with --kind, --task '
            'or --tag, or name the observation in --config')
    if with_images:
        spec = replace(base, image_size=base.image_size or ObservationSpec().image_size,
                       tcp_pose=True, gripper=True, extras=(), arms=())
        return spec, (f'observation from the data: camera {spec.image_size} px, TCP pose, '
                      f'gripper ({len(found)} episodes carry images)')
    common = frozenset.intersection(*(c.extras for c in found))
    left_out = sorted(frozenset.union(*(c.extras for c in found)) - common)
    spec = replace(base, image_size=None, tcp_pose=True, gripper=True,
                   extras=tuple(sorted(common)), arms=())
    line = ('observation from the data: TCP pose, gripper'
            + (f', extras {", ".join(spec.extras)}' if spec.extras else '')
            + f' (no camera images in the {len(found)} episodes)')
    if left_out:
        line += f'; left out, not in every episode: {", ".join(left_out)}'
    return spec, line
