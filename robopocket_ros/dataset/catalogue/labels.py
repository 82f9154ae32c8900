"""Editing finished episodes: outcome and tags, delete into ``trash/``, restore
(docs/dataset.md, *Labels, delete and restore*).

The bag's ``metadata.yaml`` ``custom_data`` is the truth (``robopocket.outcome``,
``robopocket.tags``); the index follows it, so ``rebuild_index()`` keeps every label. An
edit may run while a ``dataset_writer`` records the root: it holds the index lock
(``.index.lock``) that every index write takes, never the writer lock. Each edit

1. writes its intent, ``.edit.json`` (atomically); while it exists readers read the bags,
2. runs its steps, each an atomic rename, in an order that never lets the index hold a label
   its bag lacks or an episode that is in the trash,
3. removes the intent.

The steps are idempotent: after a crash between any two, the next edit or writer start
(:func:`finish_pending`) runs them all again from the intent and the root is whole.
"""

from __future__ import annotations

import enum
import json
import logging
import os
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Final, Literal, get_args

import yaml

from robopocket_ros.dataset.catalogue.index import (
    EpisodeRecord,
    index_key,
    read_bag_info,
    read_bag_meta,
)
from robopocket_ros.dataset.catalogue.root import Catalogue
from robopocket_ros.dataset.errors import DatasetError, UnknownEpisodeError
from robopocket_ros.dataset.meta import EpisodeMeta, check_episode_id
from robopocket_ros.domain.events import Outcome, check_outcome, check_tags
from robopocket_ros.util.atomic import fsync_path, write_atomic

LOG = logging.getLogger(__name__)

EditAction = Literal['label', 'delete', 'restore']
EDIT_ACTIONS: tuple[EditAction, ...] = get_args(EditAction)
_PREFIX = 'robopocket.'


class _Keep(enum.Enum):
    KEEP = 'keep'


KEEP: Final = _Keep.KEEP
"""``label(outcome=KEEP)``: leave the outcome as it is."""


@dataclass(frozen=True)
class Edit:
    """One edit as its intent file holds it: the labels an episode ends with (not the
    change, so running it twice is running it once), or a delete or restore."""

    action: EditAction
    episode: str
    outcome: Outcome | None = None
    tags: tuple[str, ...] = ()

    def to_json(self) -> str:
        """The intent file's text."""
        return json.dumps({**asdict(self), 'tags': list(self.tags)}, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Edit:
        """Parse an intent file; raises DatasetError if it is not one."""
        try:
            raw = json.loads(text)
            action = next(a for a in EDIT_ACTIONS if a == raw['action'])
            return cls(action, check_episode_id(str(raw['episode'])),
                       check_outcome(raw.get('outcome')), check_tags(raw.get('tags', [])))
        except (json.JSONDecodeError, KeyError, TypeError, StopIteration) as exc:
            raise DatasetError(f'bad edit intent {text!r}: {exc!r}') from exc


def label(root: Catalogue, episode_id: str, *, outcome: Outcome | _Keep | None = KEEP,
          add_tags: Iterable[str] = (), remove_tags: Iterable[str] = ()) -> EpisodeMeta:
    """Set (or, with None, clear) a finished episode's outcome, add and remove tags; returns
    its metadata as saved. Raises UnknownEpisodeError, DatasetError or EventError (a bad
    label)."""
    added, removed = check_tags(list(add_tags)), set(remove_tags)
    with root.index.lock:
        finish_pending(root)
        meta = read_bag_meta(_finished(root, episode_id))
        tags = check_tags([t for t in (*meta.tags, *added) if t not in removed])
        target = replace(meta, tags=tags,
                         outcome=meta.outcome if isinstance(outcome, _Keep)
                         else check_outcome(outcome))
        if target != meta:
            _run(root, Edit('label', episode_id, target.outcome, target.tags))
        return target


def delete(root: Catalogue, episode_id: str) -> Path:
    """Move a finished episode into ``trash/`` (nothing is ever deleted); returns where."""
    with root.index.lock:
        finish_pending(root)
        _finished(root, episode_id)
        if (root.trash_dir / episode_id).exists():
            raise DatasetError(f'the trash already holds an episode {episode_id!r}; restore '
                               'or remove it first')
        _run(root, Edit('delete', episode_id))
    return root.trash_dir / episode_id


def restore(root: Catalogue, episode_id: str) -> EpisodeRecord:
    """Move an episode back from ``trash/`` into ``episodes/`` (with its labels)."""
    with root.index.lock:
        finish_pending(root)
        if not (root.trash_dir / check_episode_id(episode_id)).is_dir():
            raise UnknownEpisodeError(f'no episode {episode_id!r} in {root.trash_dir}')
        if (root.episodes_dir / episode_id).exists():
            raise DatasetError(f'an episode {episode_id!r} exists in {root.episodes_dir}; '
                               'not restoring over it')
        _run(root, Edit('restore', episode_id))
    return root.episode(episode_id)


def trash(root: Catalogue) -> list[EpisodeRecord]:
    """The episodes in ``trash/``, in index order (unreadable ones are logged and left out)."""
    if not root.trash_dir.is_dir():
        return []
    records = []
    for bag in sorted(p for p in root.trash_dir.iterdir() if p.is_dir()):
        try:
            records.append(EpisodeRecord(read_bag_meta(bag), bag))
        except DatasetError as exc:
            LOG.error('skipping unreadable trashed episode %s: %s', bag, exc)
    return sorted(records, key=lambda r: index_key(r.meta))


def finish_pending(root: Catalogue) -> Edit | None:
    """Complete the edit a crash left half done (if any); returns it. Takes the index lock."""
    with root.index.lock:
        path = root.index.edit_path
        if not path.is_file():
            return None
        edit = Edit.from_json(path.read_text(encoding='utf8'))
        LOG.warning('%s: finishing the %s of episode %s that was interrupted', root.root,
                    edit.action, edit.episode)
        _run(root, edit)
        return edit


def edit_steps(root: Catalogue, edit: Edit) -> Iterator[str]:
    """Do ``edit`` step by step, yielding each step's name once it is on disk: the intent,
    the edit's own steps, the intent removed. The caller holds the index lock; leaving the
    iteration part way is what a crash leaves (:func:`finish_pending` completes it)."""
    write_atomic(root.index.edit_path, edit.to_json() + '\n')
    yield 'intent'
    if edit.action == 'label':
        yield from _label_steps(root, edit)
    elif edit.action == 'delete':
        yield from _delete_steps(root, edit.episode)
    else:
        yield from _restore_steps(root, edit.episode)
    root.index.edit_path.unlink()
    fsync_path(root.root)
    yield 'done'


def _run(root: Catalogue, edit: Edit) -> None:
    for _ in edit_steps(root, edit):
        pass


def _finished(root: Catalogue, episode_id: str) -> Path:
    """The bag of a finished episode, or a clear error why there is none."""
    bag = root.episodes_dir / check_episode_id(episode_id)
    if bag.is_dir():
        return bag
    if (root.incoming / episode_id).exists():
        raise DatasetError(f'episode {episode_id!r} is still being recorded (in '
                           f'{root.incoming}); wait until it is saved')
    where = ' (it is in the trash: restore it first)' if (root.trash_dir / episode_id).is_dir() \
        else ''
    raise UnknownEpisodeError(f'no episode {episode_id!r} in {root.episodes_dir}{where}')


def _label_steps(root: Catalogue, edit: Edit) -> Iterator[str]:
    bag = root.episodes_dir / edit.episode
    if not bag.is_dir():
        LOG.error('%s: episode %s is gone; its label edit is dropped', root.root, edit.episode)
        return
    meta = read_bag_meta(bag)
    target = replace(meta, outcome=edit.outcome, tags=edit.tags)
    # First the index keeps only what the bag has now and will have (never more than the bag).
    shared = replace(meta, outcome=meta.outcome if meta.outcome == edit.outcome else None,
                     tags=tuple(t for t in meta.tags if t in edit.tags))
    root.index.add(shared)
    yield 'index: the labels both have'
    write_labels(bag, target)
    yield 'bag: the new labels'
    root.index.add(target)
    yield 'index: the new labels'


def _delete_steps(root: Catalogue, episode_id: str) -> Iterator[str]:
    source, target = root.episodes_dir / episode_id, root.trash_dir / episode_id
    root.index.remove(episode_id)
    yield 'index: without the episode'
    if source.is_dir() and not target.exists():
        _move(source, target)
    yield 'bag: into the trash'


def _restore_steps(root: Catalogue, episode_id: str) -> Iterator[str]:
    source, target = root.trash_dir / episode_id, root.episodes_dir / episode_id
    if source.is_dir() and not target.exists():
        _move(source, target)
    yield 'bag: back into episodes'
    if target.is_dir():
        root.index.add(read_bag_meta(target))
    yield 'index: with the episode'


def _move(source: Path, target: Path) -> None:
    """One rename(2), made durable (both parent directories fsynced)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    os.rename(source, target)
    fsync_path(target.parent)
    fsync_path(source.parent)


def write_labels(bag: Path, meta: EpisodeMeta) -> None:
    """Rewrite a finished bag's ``metadata.yaml`` atomically with ``meta`` as its robopocket
    ``custom_data``; every other rosbag2 field stays as it is."""
    path = bag / 'metadata.yaml'
    doc, info = read_bag_info(path)
    others = {k: v for k, v in (info.get('custom_data') or {}).items()
              if not k.startswith(_PREFIX)}
    info['custom_data'] = {**others, **meta.to_custom_data()}
    write_atomic(path, yaml.safe_dump(doc, default_flow_style=False, allow_unicode=True))
