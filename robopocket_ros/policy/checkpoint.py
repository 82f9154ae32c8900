"""The checkpoint: one file with weights, model config, normaliser, version and sha256.

Layout (docs/policy.md)::

    b'RPCKPT1\\n' | header length (8 bytes, big endian) | header JSON | payload

The header holds the format, version, creation time, model config, normaliser statistics,
payload length and ``sha256``: the SHA-256 of the header JSON *without* the sha256 key
(compact, sorted keys) followed by the payload. The payload is ``torch.save`` of
``{'state_dict': ..., 'training': ...}`` and is read back with ``weights_only=True``, so a
checkpoint from the network cannot run code. Loading checks every part and raises
:class:`CheckpointError` saying what is wrong.
"""

from __future__ import annotations

import hashlib
import io
import json
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from robopocket_ros.policy.config import PolicyConfig
from robopocket_ros.policy.errors import (
    CheckpointError,
    EncoderError,
    NormalizerError,
    PolicyConfigError,
)
from robopocket_ros.policy.normalizer import Normalizer
from robopocket_ros.util.atomic import write_atomic

MAGIC = b'RPCKPT1\n'
FORMAT = 'robopocket-policy'
FORMAT_VERSION = 1
HEADER_KEYS = ('format', 'format_version', 'version', 'created_ns', 'config', 'normalizer',
               'payload_bytes', 'sha256')
MAX_HEADER_BYTES = 16 * 1024 * 1024


def _canonical(header: dict[str, Any]) -> bytes:
    body = {k: v for k, v in header.items() if k != 'sha256'}
    return json.dumps(body, sort_keys=True, separators=(',', ':')).encode()


@dataclass
class Checkpoint:
    """A trained policy as data. ``state_dict`` holds the weights to serve (EMA if used);
    ``training`` optionally holds what resuming needs (optimizer, step, raw weights)."""

    config: PolicyConfig
    normalizer: Normalizer
    state_dict: dict[str, torch.Tensor]
    version: str
    created_ns: int = field(default_factory=time.time_ns)
    training: dict[str, Any] | None = None
    sha256: str = ''

    def to_bytes(self, include_training: bool = True) -> bytes:
        """The file's bytes; ``include_training`` False drops the resume state (for sending
        weights to an inference node)."""
        buf = io.BytesIO()
        payload_obj: dict[str, Any] = {
            'state_dict': {k: v.detach().cpu() for k, v in self.state_dict.items()},
            'training': self.training if include_training else None,
        }
        torch.save(payload_obj, buf)
        payload = buf.getvalue()
        header: dict[str, Any] = {
            'format': FORMAT, 'format_version': FORMAT_VERSION, 'version': self.version,
            'created_ns': int(self.created_ns), 'config': self.config.to_dict(),
            'normalizer': self.normalizer.to_dict(), 'payload_bytes': len(payload),
        }
        digest = hashlib.sha256(_canonical(header) + payload).hexdigest()
        header['sha256'] = digest
        self.sha256 = digest
        head = json.dumps(header, separators=(',', ':')).encode()
        return MAGIC + struct.pack('>Q', len(head)) + head + payload

    @classmethod
    def from_bytes(cls, data: bytes | bytearray | memoryview) -> Checkpoint:
        """Parse and validate a checkpoint (sha256, keys, config, normaliser, weight shapes)."""
        raw = bytes(data)
        if not raw.startswith(MAGIC):
            raise CheckpointError(
                f'not a robopocket checkpoint: the first bytes are {raw[:8]!r}, expected '
                f'{MAGIC!r} (was it written by robopocket train / the trainer node?)')
        if len(raw) < len(MAGIC) + 8:
            raise CheckpointError(f'checkpoint truncated: {len(raw)} bytes')
        (head_len,) = struct.unpack('>Q', raw[len(MAGIC):len(MAGIC) + 8])
        start = len(MAGIC) + 8
        if head_len > MAX_HEADER_BYTES or start + head_len > len(raw):
            raise CheckpointError(
                f'checkpoint truncated or corrupt: header length {head_len}, file {len(raw)} '
                'bytes; copy the file again')
        try:
            header = json.loads(raw[start:start + head_len])
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CheckpointError(f'checkpoint header is corrupt ({exc}); copy it again') from exc
        if not isinstance(header, dict):
            raise CheckpointError('checkpoint header is not a JSON object')
        missing = [k for k in HEADER_KEYS if k not in header]
        if missing:
            raise CheckpointError(f'checkpoint header lacks {missing}')
        if header['format'] != FORMAT or header['format_version'] != FORMAT_VERSION:
            raise CheckpointError(
                f"checkpoint format {header['format']!r} v{header['format_version']} is not "
                f'{FORMAT!r} v{FORMAT_VERSION}: upgrade robopocket_ros or re-export it')
        payload = raw[start + head_len:]
        if len(payload) != header['payload_bytes']:
            raise CheckpointError(
                f"checkpoint payload is {len(payload)} bytes, header says "
                f"{header['payload_bytes']}: the file is truncated; copy it again")
        digest = hashlib.sha256(_canonical(header) + payload).hexdigest()
        if digest != header['sha256']:
            raise CheckpointError(
                f"checkpoint sha256 mismatch: expected {header['sha256']}, got {digest}; "
                'the file is corrupt, copy or publish it again')
        try:
            config = PolicyConfig.from_dict(header['config'])
            normalizer = Normalizer.from_dict(header['normalizer'])
        except (PolicyConfigError, NormalizerError, TypeError, ValueError) as exc:
            raise CheckpointError(f'checkpoint config is invalid: {exc}') from exc
        try:
            body = torch.load(io.BytesIO(payload), map_location='cpu', weights_only=True)
        except Exception as exc:  # torch raises several types for a bad pickle
            raise CheckpointError(f'checkpoint weights cannot be read: {exc}') from exc
        if not isinstance(body, dict) or not isinstance(body.get('state_dict'), dict):
            raise CheckpointError('checkpoint payload lacks a state_dict')
        ckpt = cls(config=config, normalizer=normalizer, state_dict=body['state_dict'],
                   version=str(header['version']), created_ns=int(header['created_ns']),
                   training=body.get('training'), sha256=digest)
        ckpt.validate()
        return ckpt

    def validate(self) -> None:
        """Check that normaliser and weights fit the config (by building the config's model
        and comparing every weight's name and shape) and that every weight is finite; raises
        CheckpointError naming the mismatch."""
        from robopocket_ros.policy.model import DiffusionModel

        cfg = self.config
        if self.normalizer.action_dim != cfg.action_dim:
            raise CheckpointError(
                f'normaliser has {self.normalizer.action_dim} action dims, config '
                f'{cfg.action_dim}')
        if self.normalizer.low_dim_size != cfg.low_dim_size:
            raise CheckpointError(
                f'normaliser has {self.normalizer.low_dim_size} low-dim values, the '
                f'observation spec makes {cfg.low_dim_size}')
        try:
            expected = DiffusionModel(cfg, load_pretrained=False).state_dict()
        except EncoderError as exc:
            raise CheckpointError(f'cannot build the model of this checkpoint: {exc}') from exc
        missing = sorted(set(expected) - set(self.state_dict))
        unexpected = sorted(set(self.state_dict) - set(expected))
        wrong = [f'{k} {tuple(self.state_dict[k].shape)} vs {tuple(v.shape)}'
                 for k, v in expected.items()
                 if k in self.state_dict and tuple(self.state_dict[k].shape) != tuple(v.shape)]
        if missing or unexpected or wrong:
            raise CheckpointError(
                f'checkpoint weights do not match its config: missing {missing[:5]}, '
                f'unexpected {unexpected[:5]}, wrong shape {wrong[:5]} '
                f'({len(missing)}/{len(unexpected)}/{len(wrong)} in all)')
        broken = [k for k, v in self.state_dict.items()
                  if v.is_floating_point() and not bool(torch.isfinite(v).all())]
        if broken:
            raise CheckpointError(
                f'checkpoint weights are not finite (NaN or inf) in {broken[:5]} '
                f'({len(broken)} tensors in all): the training diverged; serve or resume '
                'from an earlier checkpoint')

    def save(self, path: str | Path, include_training: bool = True) -> Path:
        """Write atomically (temporary file, fsync, rename); returns the path."""
        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        return write_atomic(target, self.to_bytes(include_training))

    @classmethod
    def load(cls, path: str | Path) -> Checkpoint:
        """Read and validate a checkpoint file."""
        p = Path(path).expanduser()
        try:
            data = p.read_bytes()
        except OSError as exc:
            raise CheckpointError(f'cannot read checkpoint {p}: {exc.strerror}') from exc
        try:
            return cls.from_bytes(data)
        except CheckpointError as exc:
            raise CheckpointError(f'{p}: {exc}') from exc
