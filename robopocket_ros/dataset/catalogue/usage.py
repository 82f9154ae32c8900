"""How big a data root is and how much disk it has left (``/dataset/status``)."""

from __future__ import annotations

import shutil
from typing import Any

from robopocket_ros.dataset.catalogue.root import Catalogue

WARN_FACTOR = 2
"""Free disk below this many times the writer's start-refusal threshold is a warning."""


class UsageMeter:
    """Measures a data root; each finished bag's size is read once."""

    def __init__(self, root: Catalogue, min_free_bytes: int) -> None:
        self.root = root
        self.min_free_bytes = min_free_bytes
        self._sizes: dict[str, int] = {}

    def measure(self) -> dict[str, Any]:
        """``{data_root, episodes, hours, disk_bytes, free_bytes, free_warning}``."""
        metas = self.root.load_index()
        for meta in metas:
            if meta.episode_id not in self._sizes:
                bag = self.root.episodes_dir / meta.episode_id
                self._sizes[meta.episode_id] = sum(
                    p.stat().st_size for p in bag.iterdir() if p.is_file()
                ) if bag.is_dir() else 0
        free = shutil.disk_usage(self.root.root).free
        return {
            'data_root': str(self.root.root), 'episodes': len(metas),
            'hours': round(sum(m.duration_s for m in metas) / 3600, 4),
            'disk_bytes': sum(self._sizes.get(m.episode_id, 0) for m in metas),
            'free_bytes': free,
            'free_warning': free < WARN_FACTOR * self.min_free_bytes}
