"""The running system of a demo: the five nodes under a Supervisor, and what the demo reads
back from them without ROS (the bridge's WebSocket and the trainer's state files)."""

from __future__ import annotations

import json
import logging
import os
import random
import secrets
import socket
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robopocket_ros.demo.errors import DemoError
from robopocket_ros.training.online import LATEST_CHECKPOINT, STATE_FILE
from robopocket_ros.util.launcher import ALL_NODES, Supervisor, default_spec

LOG = logging.getLogger(__name__)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return int(sock.getsockname()[1])


def node_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The nodes' environment: the caller's, with DDS kept on loopback and a domain id
    (the caller's ``ROS_DOMAIN_ID``, else a random one so that concurrent demos don't meet)."""
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if not env.get('ROS_DOMAIN_ID'):
        env['ROS_DOMAIN_ID'] = str(random.SystemRandom().randrange(1, 230))
    return env


@dataclass(frozen=True)
class SystemSettings:
    """How the demo starts the nodes."""

    data_root: Path
    base_checkpoint: Path
    log_dir: Path
    max_steps: int
    sync_every: int
    batch_size: int
    lr: float
    encoder_lr: float
    online_fraction: float
    seed: int
    port: int
    token: str

    @property
    def state_dir(self) -> Path:
        """Where the trainer keeps ``latest.ckpt`` and ``online_state.json``."""
        return self.data_root / 'trainer'

    @property
    def url(self) -> str:
        """The bridge's WebSocket address."""
        return f'ws://127.0.0.1:{self.port}/v1'

    @property
    def dashboard_url(self) -> str:
        """The bridge's fleet-dashboard WebSocket."""
        return f'ws://127.0.0.1:{self.port}/dashboard/v1'

    @classmethod
    def create(cls, data_root: Path, base_checkpoint: Path, log_dir: Path, *, max_steps: int,
               sync_every: int, batch_size: int, lr: float, encoder_lr: float,
               online_fraction: float, seed: int) -> SystemSettings:
        """Settings with a free loopback port and a fresh random token."""
        return cls(data_root=data_root, base_checkpoint=base_checkpoint, log_dir=log_dir,
                   max_steps=max_steps, sync_every=sync_every, batch_size=batch_size, lr=lr,
                   encoder_lr=encoder_lr, online_fraction=online_fraction, seed=seed,
                   port=free_port(), token=secrets.token_hex(16))

    def overrides(self) -> dict[str, dict[str, str]]:
        """Parameter overrides per node (everything else from config/<node>.yaml)."""
        return {
            'phone_bridge': {'bridge.host': '127.0.0.1', 'bridge.port': str(self.port),
                             'bridge.token': self.token},
            'validator': {},
            'inference': {'torch_threads': '1'},
            'trainer': {
                'data_root': str(self.data_root), 'base_checkpoint': str(self.base_checkpoint),
                'state_dir': str(self.state_dir), 'online.max_steps': str(self.max_steps),
                'online.sync_every': str(self.sync_every),
                'online.batch_size': str(self.batch_size), 'online.lr': repr(float(self.lr)),
                'online.encoder_lr': repr(float(self.encoder_lr)),
                'online.online_fraction': repr(float(self.online_fraction)),
                'online.seed': str(self.seed), 'torch_threads': '1', 'online.rescan_s': '2.0',
                'online.device': 'auto',
            },
            'dataset_writer': {'data_root': str(self.data_root)},
        }


class DemoSystem:
    """The five nodes of ``robopocket up``, started with the demo's settings."""

    def __init__(self, settings: SystemSettings, env: Mapping[str, str],
                 extra: Mapping[str, Mapping[str, str]] | None = None) -> None:
        """``extra``: more parameter overrides per node (benchmarks compare settings)."""
        self.settings = settings
        overrides = settings.overrides()
        for node, params in (extra or {}).items():
            overrides[node] = {**overrides[node], **params}
        env = dict(env)
        env.setdefault('ROS_LOG_DIR', str(settings.log_dir / 'ros'))
        self.supervisor = Supervisor([default_spec(n, overrides[n]) for n in ALL_NODES],
                                     env=env, log_dir=settings.log_dir)
        self.exit_codes: dict[str, int] = {}

    def start(self) -> None:
        """Start every node (logs in ``log_dir/<node>.log``)."""
        self.supervisor.start()

    def check(self) -> None:
        """Raise DemoError if a node has exited."""
        exited = self.supervisor.first_exit()
        if exited is not None:
            name, code = exited
            raise DemoError(f'node {name} exited with code {code}: see '
                            f'{self.settings.log_dir / (name + ".log")}')

    def stop(self) -> dict[str, int]:
        """Stop every node (SIGINT, then SIGTERM, then SIGKILL); returns the exit codes."""
        self.exit_codes = self.supervisor.stop()
        return self.exit_codes

    # -- the trainer's files ------------------------------------------------------------------

    def trainer_state(self) -> dict[str, Any] | None:
        """``online_state.json`` (version, step, episodes) once the trainer has synced."""
        path = self.settings.state_dir / STATE_FILE
        try:
            data = json.loads(path.read_text(encoding='utf8'))
        except (OSError, ValueError):
            return None
        return data if isinstance(data, dict) else None

    def latest_checkpoint(self) -> Path:
        """The trainer's last published model."""
        return self.settings.state_dir / LATEST_CHECKPOINT

    def wait_for_trainer(self, step: int, timeout_s: float, poll_s: float = 0.5
                         ) -> dict[str, Any]:
        """Block until the trainer has saved step ``step``; returns its state file."""
        deadline = time.monotonic() + timeout_s
        last = -1
        while True:
            self.check()
            state = self.trainer_state()
            if state is not None:
                if int(state.get('step', -1)) >= step:
                    return state
                if state.get('step') != last:
                    last = int(state.get('step', -1))
                    LOG.info('trainer at step %d of %d', last, step)
            if time.monotonic() > deadline:
                raise DemoError(f'the trainer did not reach step {step} within {timeout_s:.0f}'
                                f' s (last saved: {last}); see '
                                f'{self.settings.log_dir / "trainer.log"}')
            time.sleep(poll_s)
