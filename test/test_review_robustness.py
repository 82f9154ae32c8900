"""Review findings with real parts: the clock bound under asymmetric jitter, and SIGKILL of
a process while it saves a checkpoint or commits an episode bag."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from policy_helpers import GoalDataset, goal_config, tiny_model

from robopocket_ros.dataset import DataRoot
from robopocket_ros.dataset.catalogue.index import parse_index, read_bag_meta
from robopocket_ros.policy.checkpoint import Checkpoint
from robopocket_ros.protocol import ClockEstimator, ClockSample
from robopocket_ros.training.online import LATEST_CHECKPOINT, OnlineConfig, OnlineFinetuner

REPO = Path(__file__).resolve().parents[1]

OFFSET_NS = -2_400_000_000
START_NS = 10**18


@pytest.mark.parametrize(('seed', 'drift'),
                         [(0, 0.0), (1, 0.0), (2, 0.0), (3, 30e-6), (4, -100e-6)])
def test_clock_bound_holds_the_true_offset_under_asymmetric_jitter(seed: int, drift: float):
    """400 pings 50 ms apart (20 s: the drift fit takes part), uplink 1–40 ms, downlink
    1–5 ms: after every sample the true offset lies within estimate ± reported bound, and a
    phone stamp maps back to within the bound."""
    rng = np.random.default_rng(seed)
    est = ClockEstimator()
    t = START_NS
    misses = []
    for i in range(400):
        def phone(server_ns: float) -> float:
            return server_ns + OFFSET_NS + drift * (server_ns - START_NS)
        down, up = rng.uniform(1e6, 5e6), rng.uniform(1e6, 40e6)
        rx = phone(t + down)
        hold = rng.uniform(0, 2e6)
        e = est.add(ClockSample(t, int(rx), int(rx + hold), int(t + down + hold + up)))
        truth = OFFSET_NS + drift * (e.ref_ns - START_NS)
        if abs(e.offset_ns - truth) > e.bound_ns + 1:
            misses.append((i, e.offset_ns - truth, e.bound_ns, e.drift))
        mapped = est.to_server_ns(int(phone(t)))
        if abs(mapped - t) > e.bound_ns + 2:
            misses.append((i, mapped - t, e.bound_ns, e.drift))
        t += 50_000_000
    assert not misses, f'{len(misses)} samples outside the bound, first {misses[:3]}'
    assert est.estimate is not None and est.estimate.bound_ns < 5e6


SYNC_LOOP = '''
import os, signal, sys
from robopocket_ros.training.online import OnlineConfig, OnlineFinetuner
data, base, state, crash = sys.argv[1:5]
trainer = OnlineFinetuner(data, base, state, OnlineConfig(), lambda checkpoint: None)
print('ready', trainer.status.resumed, trainer.status.version, flush=True)
while True:
    checkpoint = trainer.sync()          # trainer.checkpoint(...).save(latest.ckpt) + state
    print('saved', checkpoint.created_ns, flush=True)
    if crash == 'half-written':          # the next save dies with half its bytes written
        real_fdopen = os.fdopen

        class HalfThenDie:
            def __init__(self, fd, mode):
                self.file = real_fdopen(fd, mode)
            def __enter__(self):
                return self
            def __exit__(self, *exc):
                return False
            def write(self, data):
                self.file.write(data[:len(data) // 2])
                self.file.flush()
                os.kill(os.getpid(), signal.SIGKILL)
        os.fdopen = HalfThenDie
'''


def _kill_after(proc: subprocess.Popen[str], delay_s: float) -> list[str]:
    """SIGKILL ``proc`` ``delay_s`` after it printed 'ready' (unless it died); its complete
    lines (the kill may cut the last one short: it is left out)."""
    assert proc.stdout is not None
    lines = [proc.stdout.readline().strip()]
    assert lines[0].startswith('ready'), lines
    try:
        proc.wait(timeout=delay_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGKILL)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL, out
    return lines + out.split('\n')[:-1]


def _sync_until_killed(tmp_path: Path, base: Path, crash: str, delay_s: float) -> list[int]:
    """Run SYNC_LOOP on ``tmp_path``; the created_ns of the checkpoints it saved."""
    proc = subprocess.Popen(
        [sys.executable, '-c', SYNC_LOOP, str(tmp_path / 'data'), str(base),
         str(tmp_path / 'state'), crash],
        cwd=REPO, env=dict(os.environ), stdout=subprocess.PIPE, text=True)
    try:
        lines = _kill_after(proc, delay_s)
    finally:
        proc.kill()
    return [int(line.split()[1]) for line in lines if line.startswith('saved')]


def _base_checkpoint(tmp_path: Path) -> Path:
    """A base whose latest.ckpt (weights, EMA and Adam state) is about 30 MB."""
    config = goal_config(down_dims=(128, 256))
    return Checkpoint(config, GoalDataset(16).normalizer(), dict(tiny_model(config).state_dict()),
                      'base-v1').save(tmp_path / 'base.ckpt')


def test_trainer_killed_while_saving_resumes_from_a_complete_checkpoint(tmp_path: Path):
    """A trainer process SIGKILLed at random times while it saves latest.ckpt in a loop:
    every restart finds a whole checkpoint (the last saved or the one being written, never
    an older one) and resumes from it instead of falling back to the base."""
    base = _base_checkpoint(tmp_path)
    latest = tmp_path / 'state' / LATEST_CHECKPOINT
    rng = random.Random(11)
    for _ in range(3):
        saved = _sync_until_killed(tmp_path, base, 'random', rng.uniform(0.05, 1.2))
        if not latest.exists():
            assert not saved
            continue
        loaded = Checkpoint.load(latest)         # never half a file
        assert loaded.version != 'base-v1'
        assert loaded.created_ns >= max(saved, default=0)
    assert latest.stat().st_size > 4_000_000
    restarted = OnlineFinetuner(tmp_path / 'data', base, tmp_path / 'state', OnlineConfig(),
                                lambda checkpoint: None)
    assert restarted.status.resumed
    assert restarted.status.version == Checkpoint.load(latest).version


def test_trainer_killed_with_half_a_checkpoint_written_resumes_from_the_previous_one(
        tmp_path: Path):
    """SIGKILL with half of the new latest.ckpt's bytes on disk: the restart resumes from
    the previous complete checkpoint (not the base) and removes the half-written file."""
    base = _base_checkpoint(tmp_path)
    saved = _sync_until_killed(tmp_path, base, 'half-written', 30.0)
    assert len(saved) == 1
    latest = Checkpoint.load(tmp_path / 'state' / LATEST_CHECKPOINT)
    assert latest.created_ns == saved[0]
    [partial] = (tmp_path / 'state').glob('.latest.ckpt.*.tmp')   # the cut-off save
    restarted = OnlineFinetuner(tmp_path / 'data', base, tmp_path / 'state', OnlineConfig(),
                                lambda checkpoint: None)
    assert restarted.status.resumed
    assert restarted.status.version == latest.version != 'base-v1'
    assert not partial.exists()             # removed at the restart, not left to pile up


RECORD_LOOP = '''
import os, pathlib, signal, sys
sys.path.insert(0, sys.argv[2])
from dataset_helpers import line_episode, make_meta
from robopocket_ros.dataset import DataRoot
from robopocket_ros.dataset.catalogue import index, root as catalogue
data, _, prefix, crash = sys.argv[1:5]


def die_before(owner, name, when=lambda *args: True):
    # SIGKILL this process when the real code reaches owner.name (a crash point).
    real = getattr(owner, name)
    def crash_here(*args, **kwargs):
        if when(*args):
            os.kill(os.getpid(), signal.SIGKILL)
        return real(*args, **kwargs)
    setattr(owner, name, crash_here)


if crash == 'closed':          # bag closed in .incoming, not yet renamed
    die_before(catalogue.Catalogue, 'commit')
elif crash == 'renamed':       # in episodes/, not yet in the index
    die_before(index.EpisodeIndex, 'add')
elif crash == 'indexed':       # indexed, start metadata (.json sidecar) not yet removed
    die_before(pathlib.Path, 'unlink', lambda path, *a: path.suffix == '.json')
root = DataRoot(data)
report = root.acquire()
print('ready', len(report.recovered), len(report.quarantined), flush=True)
n = 0
while True:
    episode_id = f'{prefix}_{n:04d}'
    meta = make_meta(episode_id, start_ns=10**18 + n * 10**9)
    writer = root.begin(meta)
    messages = line_episode('pocket_left', meta.start_ns, 20, images=False)
    for topic, msgtype, data, log in messages:
        writer.write(topic, msgtype, data, log)
    writer.finish('complete', messages[-1][3])   # close, fsync, rename, index
    print('committed', episode_id, flush=True)
    n += 1
'''


def _record_until_killed(data: Path, prefix: str, crash: str, rng: random.Random) -> list[str]:
    """Run RECORD_LOOP until it crashes itself at ``crash`` or is killed at random."""
    proc = subprocess.Popen(
        [sys.executable, '-c', RECORD_LOOP, str(data), str(REPO / 'test'), prefix, crash],
        cwd=REPO, env=dict(os.environ), stdout=subprocess.PIPE, text=True)
    try:
        if crash != 'random':
            out, _ = proc.communicate(timeout=60)
            assert proc.returncode == -signal.SIGKILL, out
            return out.split('\n')
        return _kill_after(proc, rng.uniform(0.05, 1.0))
    finally:
        proc.kill()


def _check_data_root(data: Path, committed: set[str]) -> tuple[int, int]:
    """After a restart's recovery: nothing left in .incoming, every episode whole and indexed
    once, every committed one present and complete. Returns (episodes, quarantined)."""
    incoming = [p.name for p in (data / '.incoming').iterdir() if not p.name.startswith('.')]
    assert not incoming, f'left in .incoming: {incoming}'
    on_disk = {p.name for p in (data / 'episodes').iterdir()}
    indexed = [m.episode_id for m in parse_index(data / 'index.jsonl')]
    assert len(indexed) == len(set(indexed)), f'indexed twice: {indexed}'
    assert set(indexed) == on_disk
    quarantined = {p.name for p in (data / 'quarantine').iterdir()}
    assert not on_disk & quarantined, on_disk & quarantined
    assert committed <= on_disk, committed - on_disk
    for name in on_disk:
        meta = read_bag_meta(data / 'episodes' / name)     # a whole, closed bag
        if name in committed:
            assert (meta.status, meta.frames) == ('complete', 20), (name, meta)
        else:                                              # recovered after the kill
            assert meta.status in ('complete', 'incomplete'), (name, meta)
            assert 0 < meta.frames <= 20, (name, meta)
    return len(on_disk), len(quarantined)


def test_writer_killed_while_committing_bags_recovers_each_episode_once(tmp_path: Path):
    """A process recording short episodes with the real DataRoot, SIGKILLed at random times:
    each next start recovers or quarantines what was in flight, and no episode is half in
    episodes/ or indexed twice."""
    data = tmp_path / 'data'
    rng = random.Random(5)
    committed: set[str] = set()
    for round_ in range(6):
        lines = _record_until_killed(data, f'r{round_}', 'random', rng)
        committed |= {words[1] for words in map(str.split, lines)
                      if len(words) == 2 and words[0] == 'committed'}
        root = DataRoot(data)
        root.acquire()                                      # recovery, as a restart does
        try:
            _check_data_root(data, committed)
        finally:
            root.release()
    assert len(committed) >= 6


@pytest.mark.parametrize('crash', ['closed', 'renamed', 'indexed'])
def test_writer_killed_between_close_and_index_recovers_the_whole_episode(
        tmp_path: Path, crash: str):
    """SIGKILL at each step of an episode's commit (closed but not renamed, renamed but not
    indexed, indexed but its start metadata not removed): the next start has the episode
    once, complete with every frame, in episodes/ and in the index."""
    data = tmp_path / 'data'
    lines = _record_until_killed(data, 'take', crash, random.Random(0))
    assert not any(line.startswith('committed') for line in lines)
    root = DataRoot(data)
    report = root.acquire()
    try:
        assert not report.quarantined
        assert len(report.recovered) == (crash == 'closed')   # the others were moved already
        assert _check_data_root(data, {'take_0000'}) == (1, 0)
    finally:
        root.release()
