"""Across hosts vs on one host, side by side in one run (hosts: Linux network namespaces on
one Linux bridge, test/netns.py; needs root):

1. Instant loop: a correction's ``stop`` → the first foresight from a model trained on it.
   Four hosts (bridge + phone, dataset writer, trainer with its own data root mirroring the
   writer's over HTTP, inference; UDP only, static peers) vs all four nodes on one host
   sharing one data root (default transports). The tiny TCP pose + gripper policy of the
   multi-host tests (test/policy_helpers.py): the figure is the system's overhead, not
   training time (bench/instant_loop.py measures the default image policy).
2. Episode transfer of one bag of ``--episode-mb`` MB: the HTTP mirror (EpisodeServer →
   EpisodeMirror) and the alternative of the issue, the bag's bytes as UInt8MultiArray chunks
   over DDS (reliable, keep all; bench-only sender/receiver below), each writer → trainer
   host and on one host; then each across hosts with the trainer's link cut for
   ``--cut-s`` s, and for ``--long-cut-s`` s (longer than the mirror's read timeout and
   Fast DDS's participant lease), once a fifth of the bag has arrived: does it finish,
   intact, how long.
3. Weights: the default image policy's checkpoint on ``/model/checkpoint`` (reliable,
   transient local) to a late joiner, across hosts and on one host.

    sudo .venv/bin/python bench/multihost.py [--corrections 3] [--episode-mb 150] [--cut-s 4]
        [--long-cut-s 25] [--sync-every 10]

Prints a table, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))

from netns import PYTHON, Host, Network, sweep, unavailable  # noqa: E402

TOKEN = 'bench-multihost'
DEVICE = 'pocket_bench'
BASE = 'bench-multihost-base'
EPISODE_PORT = 8766
CHUNK = 1 << 20
CHUNK_TOPIC = '/bench/episode_chunks'
ONE_HOST = {'FASTDDS_BUILTIN_TRANSPORTS': 'DEFAULT'}
"""On one host Fast DDS keeps its default transports (shared memory + UDP)."""


# ---- roles: what runs inside a namespace (python bench/multihost.py --role ...) ---------

def _say(answer: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(answer) + '\n')
    sys.stdout.flush()


def role_serve(root: str, host: str) -> None:
    """The writer side of the HTTP transfer: serve ``root`` until stdin closes."""
    from robopocket_ros.dataset import DataRoot
    from robopocket_ros.dataset.remote.serving import EpisodeServer

    server = EpisodeServer(DataRoot(Path(root)), host, EPISODE_PORT)
    server.start()
    _say({'ready': True})
    sys.stdin.read()
    server.stop()


def role_mirror(root: str, url: str) -> None:
    """The trainer side: mirror ``url`` into ``root``, retrying after failures like the
    trainer's MirrorWorker (every second); says when a fifth has arrived, then the result."""
    from robopocket_ros.dataset import DataRoot
    from robopocket_ros.dataset.errors import MirrorError
    from robopocket_ros.dataset.remote.mirror import EpisodeMirror

    told = False

    def progress(_: str, done: int, size: int) -> None:
        nonlocal told
        if not told and done >= size // 5 and size > 1 << 20:
            told = True
            _say({'progress': done / size})

    target = DataRoot(Path(root))
    target.acquire()
    mirror = EpisodeMirror(target, url, progress)
    start, tries, errors = time.time(), 0, []
    while tries < 120:
        tries += 1
        try:
            records = mirror.sync()
        except MirrorError as exc:
            errors.append(str(exc)[:200])
            time.sleep(1.0)
            continue
        if records or target.load_index():
            break
    _say({'start': start, 'end': time.time(), 'bytes': mirror.stats.bytes, 'tries': tries,
          'resumed': mirror.stats.resumed, 'refetched': mirror.stats.refetched,
          'errors': errors})
    target.release()


def _chunk_qos() -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def role_chunk_send(path: str) -> None:
    """Publish the file as 1 MB UInt8MultiArray chunks (index in ``layout.data_offset``,
    chunk count and file size in ``layout.dim[0]``) once a receiver has matched."""
    import rclpy
    from std_msgs.msg import MultiArrayDimension, UInt8MultiArray

    rclpy.init()
    node = rclpy.create_node('chunk_sender')
    pub = node.create_publisher(UInt8MultiArray, CHUNK_TOPIC, _chunk_qos())
    data = Path(path).read_bytes()
    count = -(-len(data) // CHUNK)
    while pub.get_subscription_count() == 0:
        rclpy.spin_once(node, timeout_sec=0.05)
    start, refused = time.time(), 0
    for index in range(count):
        msg = UInt8MultiArray()
        msg.layout.data_offset = index
        msg.layout.dim = [MultiArrayDimension(label='chunks', size=count, stride=len(data))]
        msg.data = data[index * CHUNK:(index + 1) * CHUNK]
        while True:
            try:
                pub.publish(msg)
                break
            except Exception:      # the history is full of unacknowledged chunks: wait
                refused += 1
                time.sleep(0.01)
    _say({'start': start, 'published': time.time(), 'refused': refused})
    sys.stdin.read()                 # keep the writer (and its history) until told
    node.destroy_node()
    rclpy.try_shutdown()


def role_chunk_recv(out: str, timeout_s: str) -> None:
    """Write the chunks into ``out`` at their offsets until all arrived or ``timeout_s``
    passed without a new one; says when a fifth has arrived, then the result."""
    import rclpy
    from std_msgs.msg import UInt8MultiArray

    rclpy.init()
    node = rclpy.create_node('chunk_receiver')
    have: set[int] = set()
    state: dict[str, Any] = {'count': None, 'first': None, 'last': time.time(), 'dups': 0}
    handle = open(out, 'wb')

    def on_chunk(msg: UInt8MultiArray) -> None:
        index = int(msg.layout.data_offset)
        state['count'] = int(msg.layout.dim[0].size)
        state['first'] = state['first'] or time.time()
        state['last'] = time.time()
        if index in have:
            state['dups'] += 1
            return
        handle.seek(index * CHUNK)
        handle.write(bytes(msg.data))
        have.add(index)
        if len(have) == max(1, state['count'] // 5):
            _say({'progress': len(have) / state['count']})

    node.create_subscription(UInt8MultiArray, CHUNK_TOPIC, on_chunk, _chunk_qos())
    _say({'ready': True})
    while state['count'] is None or len(have) < state['count']:
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.time() - state['last'] > float(timeout_s):
            break
    handle.close()
    _say({'first': state['first'], 'end': state['last'], 'chunks': len(have),
          'of': state['count'], 'duplicates': state['dups'],
          'sha256': _sha256(Path(out)) if state['count'] == len(have) else ''})
    node.destroy_node()
    rclpy.try_shutdown()


ROLES: dict[str, Callable[..., None]] = {
    'serve': role_serve, 'mirror': role_mirror, 'chunk-send': role_chunk_send,
    'chunk-recv': role_chunk_recv}


def _sha256(path: Path) -> str:
    from robopocket_ros.dataset.remote.manifest import sha256_of

    return sha256_of(path)


# ---- the driver ----------------------------------------------------------------------

class Lines:
    """A role process on a host; ``next()`` is its next JSON line."""

    def __init__(self, host: Host, args: list[str], log: str,
                 env: dict[str, str] | None = None) -> None:
        self.proc = host.python([str(ROOT / 'bench' / 'multihost.py'), *args], log, env=env,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._stdout: IO[bytes] = self.proc.stdout  # type: ignore[assignment]

    def next(self, timeout_s: float = 300.0) -> dict[str, Any]:
        box: list[bytes] = []
        reader = threading.Thread(target=lambda: box.append(self._stdout.readline()),
                                  daemon=True)
        reader.start()
        reader.join(timeout_s)
        if not box or not box[0]:
            raise RuntimeError(f'{self.proc.args[-3:]} said nothing in {timeout_s} s '
                               f'(exit {self.proc.poll()})')
        answer: dict[str, Any] = json.loads(box[0])
        return answer

    def close(self) -> None:
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            self.proc.stdin.close()
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def make_episode(root_dir: Path, megabytes: int) -> Path:
    """One finished episode of about ``megabytes`` MB (30 Hz frames with 500 KB images of
    noise, which nothing compresses) in a new data root; returns its bag directory."""
    import numpy as np
    from dataset_helpers import frame_messages, make_meta, pose_at

    from robopocket_ros.dataset import DataRoot

    root = DataRoot(root_dir)
    root.acquire()
    start = time.time_ns()
    writer = root.begin(make_meta('bench_episode', DEVICE, start))
    rng = np.random.default_rng(0)
    frames = max(1, megabytes * 2)
    stamp = start
    for i in range(frames):
        stamp = start + i * 33_333_333
        jpeg = b'\xff\xd8\xff' + rng.bytes(500_000) + b'\xff\xd9'
        for topic, msgtype, data, log in frame_messages(DEVICE, stamp, pose_at(0.001 * i),
                                                        0.04, jpeg):
            writer.write(topic, msgtype, data, log)
    record = writer.finish('complete', stamp + 1)
    root.release()
    return record.path


def transfer_http(source: Path, writer: Host, trainer: Host, out: Path,
                  cut_s: float = 0.0, env: dict[str, str] | None = None) -> dict[str, Any]:
    """The HTTP mirror of ``source``'s episodes from writer to trainer (maybe one host)."""
    serve = Lines(writer, ['--role', 'serve', str(source), writer.ip], 'serve', env)
    mirror = None
    try:
        serve.next(60)
        mirror = Lines(trainer, ['--role', 'mirror', str(out),
                                 f'http://{writer.ip}:{EPISODE_PORT}'], 'mirror', env)
        result = _with_cut(mirror, trainer, cut_s)
    finally:
        if mirror is not None:
            mirror.close()
        serve.close()
    size = sum(p.stat().st_size for p in (source / 'episodes').rglob('*') if p.is_file())
    intact = _same_bag(source, out)
    return {'mb_s': size / 1e6 / (result['end'] - result['start']), 'seconds':
            result['end'] - result['start'], 'intact': intact, 'tries': result['tries'],
            'resumed': result['resumed'], 'refetched': result['refetched'],
            'errors': result['errors'][:2], 'cut_s': cut_s}


def transfer_dds(bag: Path, writer: Host, trainer: Host, out: Path, cut_s: float = 0.0,
                 env: dict[str, str] | None = None) -> dict[str, Any]:
    """The bag's mcap as chunks over DDS from writer to trainer (maybe one host)."""
    mcap = next(bag.glob('*.mcap'))
    recv = Lines(trainer, ['--role', 'chunk-recv', str(out), str(cut_s + 30.0)],
                 'chunk-recv', env)
    send = None
    try:
        recv.next(60)
        send = Lines(writer, ['--role', 'chunk-send', str(mcap)], 'chunk-send', env)
        result = _with_cut(recv, trainer, cut_s)
        sent = send.next(60) if result['chunks'] else {}
    finally:
        if send is not None:
            send.close()
        recv.close()
    intact = result['sha256'] == _sha256(mcap)
    seconds = result['end'] - sent['start'] if intact else float('nan')
    return {'mb_s': mcap.stat().st_size / 1e6 / seconds if intact else 0.0,
            'seconds': seconds, 'intact': intact, 'chunks': result['chunks'],
            'of': result['of'], 'duplicates': result['duplicates'],
            'refused_publishes': sent.get('refused'), 'cut_s': cut_s}


def _with_cut(receiver: Lines, trainer: Host, cut_s: float) -> dict[str, Any]:
    """The receiver's result; with ``cut_s``, the trainer's link is cut for that long
    once the receiver reports a fifth arrived."""
    answer = receiver.next()
    if 'progress' in answer:
        if cut_s:
            trainer.link_down()
            try:
                time.sleep(cut_s)
            finally:
                trainer.link_up()
        answer = receiver.next()
    return answer


def _same_bag(source: Path, target: Path) -> bool:
    from robopocket_ros.dataset import DataRoot
    from robopocket_ros.dataset.remote.manifest import ManifestCache

    ids = [m.episode_id for m in DataRoot(source).load_index()]
    if [m.episode_id for m in DataRoot(target).load_index()] != ids:
        return False
    cache = ManifestCache()
    return all(cache.manifest(source / 'episodes' / i) == cache.manifest(
        target / 'episodes' / i) for i in ids)


def weights(sender: Host, receiver: Host, env: dict[str, str] | None = None
            ) -> dict[str, Any]:
    """The default image policy's checkpoint on /model/checkpoint to a late joiner."""
    send = sender.python([str(ROOT / 'test' / 'netns_weights.py'), 'send', 'bench-weights'],
                         'weights-send', env=env, stdout=subprocess.PIPE)
    try:
        assert send.stdout is not None
        sent = json.loads(send.stdout.readline() or '{}')
        got = receiver.run([str(PYTHON),
                            str(ROOT / 'test' / 'netns_weights.py'), 'receive', '120'],
                           timeout=180, env=env)
        received = json.loads(got.stdout or '{}')
    finally:
        sender.stop(send)
    ok = received.get('sha256') == sent.get('sha256') and 'sha256' in sent
    seconds = received['received_at'] - received['subscribed_at'] if ok else float('nan')
    return {'mb': sent.get('bytes', 0) / 1e6, 'seconds': seconds, 'intact': ok}


def _step(version: str | None) -> int:
    return int(version.rsplit('-s', 1)[1]) if version and '-s' in version else -1


@contextmanager
def _lab(multi: bool, tmp: Path, sync_every: int) -> Iterator[tuple[Any, Path, Path]]:
    """The four nodes and a phone: on four hosts or one."""
    from netns_phone import PhoneProcess
    from policy_helpers import tiny_pose_checkpoint

    name = 'multi' if multi else 'single'
    network = Network(domain_id=31 if multi else 32, log_dir=tmp / f'{name}-logs')
    try:
        hosts = ([network.add(n) for n in ('bridge', 'writer', 'trainer', 'inference')]
                 if multi else [network.add('lab')] * 4)
        bridge, writer, trainer, _ = hosts
        env = None if multi else ONE_HOST
        writer_root = tmp / f'{name}-writer'
        trainer_root = tmp / f'{name}-trainer' if multi else writer_root
        base = tiny_pose_checkpoint(BASE).save(tmp / f'{name}-base.ckpt')
        params = {
            'phone_bridge': {'bridge.host': '127.0.0.1', 'bridge.port': '8765',
                             'bridge.token': TOKEN},
            'dataset_writer': {'data_root': str(writer_root),
                               **({'serve.host': writer.ip} if multi else {})},
            'trainer': {'data_root': str(trainer_root), 'base_checkpoint': str(base),
                        'online.sync_every': str(sync_every), 'online.batch_size': '8',
                        'online.rescan_s': '60.0', 'mirror_retry_s': '1.0'},
            'inference': {'device': 'cpu'}}
        for host, node in zip(hosts, params, strict=True):
            host.node(node, params[node], env)
        phone = PhoneProcess(bridge, TOKEN, DEVICE)
        yield phone, writer_root, network.log_dir / f'{trainer.name}-trainer.log'
        phone.close()
    finally:
        network.close()


def loop(multi: bool, tmp: Path, corrections: int, sync_every: int) -> list[float]:
    """Seconds from each correction's stop to the first foresight from a model that
    trained on it."""
    from robopocket_ros.dataset import DataRoot

    out = []
    with _lab(multi, tmp, sync_every) as (phone, writer_root, trainer_log):
        phone.foresight([None], 180)
        for _ in range(corrections):
            answer = phone.record()
            stopped = answer['stopped_at']
            episode = {m.client_episode: m.episode_id
                       for m in DataRoot(writer_root).load_index()}[answer['episode']]
            trained = _first_version_after_pickup(trainer_log, episode, 180)
            deadline = time.time() + 180
            while time.time() < deadline:
                history = phone.ask(cmd='history', since=stopped)['foresights']
                hit = [t for t, v in history if _step(v) >= _step(trained)]
                if hit:
                    out.append(hit[0] - stopped)
                    break
                time.sleep(0.2)
            else:
                raise RuntimeError(f'no foresight from {trained} or later')
    return out


def _first_version_after_pickup(log: Path, episode: str, timeout_s: float) -> str:
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        text = log.read_text(errors='replace')
        at = text.find(f'picked up correction {episode}')
        if at >= 0 and 'published model ' in text[at:]:
            return text[at:].split('published model ', 1)[1].split(' ', 1)[0]
        time.sleep(0.2)
    raise RuntimeError(f'the trainer never trained on {episode} (see {log})')


def main() -> None:
    """Run the bench (or a role, inside a namespace)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--corrections', type=int, default=3)
    parser.add_argument('--sync-every', type=int, default=10)
    parser.add_argument('--episode-mb', type=int, default=150)
    parser.add_argument('--cut-s', type=float, default=4.0)
    parser.add_argument('--long-cut-s', type=float, default=25.0,
                        help='a cut longer than the mirror\'s 10 s read timeout and '
                        "DDS's 20 s participant lease")
    parser.add_argument('--role', choices=sorted(ROLES))
    parser.add_argument('args', nargs='*')
    args = parser.parse_args()
    if args.role:
        ROLES[args.role](*args.args)
        return
    why_not = unavailable()
    if why_not is not None:
        sys.exit(f'bench/multihost.py needs Linux network namespaces: {why_not}')
    sweep()
    with tempfile.TemporaryDirectory(prefix='robopocket-multihost-') as tmp_name:
        tmp = Path(tmp_name)
        figures = run(tmp, args)
    print_figures(figures, args)


def run(tmp: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Every measurement; the figures."""
    figures: dict[str, Any] = {}
    for multi in (True, False):
        key = 'multi' if multi else 'single'
        figures[f'loop_{key}_s'] = loop(multi, tmp, args.corrections, args.sync_every)
    source = tmp / 'source'
    bag = make_episode(source, args.episode_mb)
    figures['episode_mb'] = sum(p.stat().st_size for p in bag.iterdir()) / 1e6
    with Network(domain_id=33, log_dir=tmp / 'transfer-logs') as network:
        writer, trainer = network.add('writer'), network.add('trainer')
        runs = (('http_multi', transfer_http, writer, trainer, 0.0, None),
                ('http_single', transfer_http, writer, writer, 0.0, ONE_HOST),
                ('dds_multi', transfer_dds, writer, trainer, 0.0, None),
                ('dds_single', transfer_dds, writer, writer, 0.0, ONE_HOST),
                ('http_cut', transfer_http, writer, trainer, args.cut_s, None),
                ('dds_cut', transfer_dds, writer, trainer, args.cut_s, None),
                ('http_long_cut', transfer_http, writer, trainer, args.long_cut_s, None),
                ('dds_long_cut', transfer_dds, writer, trainer, args.long_cut_s, None))
        for name, how, a, b, cut, env in runs:
            target = tmp / name
            figures[name] = how(source if how is transfer_http else bag, a, b,
                                target, cut, env)
            _remove(target)
        figures['weights_multi'] = weights(writer, trainer)
        figures['weights_single'] = weights(writer, writer, ONE_HOST)
    return figures


def _remove(path: Path) -> None:
    import shutil

    if path.is_dir():
        shutil.rmtree(path)
    elif path.exists():
        path.unlink()


def print_figures(f: dict[str, Any], args: argparse.Namespace) -> None:
    """The table, then the JSON line."""
    med = {k: statistics.median(f[f'loop_{k}_s']) for k in ('multi', 'single')}
    print(f"{'figure':<58}{'4 hosts':>11}{'1 host':>11}")
    print(f"{'correction stop -> foresight from it, median (s)':<58}"
          f"{med['multi']:>11.2f}{med['single']:>11.2f}")
    for i, (multi, single) in enumerate(zip(f['loop_multi_s'], f['loop_single_s'],
                                            strict=True)):
        print(f"{f'  correction {i + 1} (s)':<58}{multi:>11.2f}{single:>11.2f}")
    print(f"{'episode transfer, HTTP mirror (MB/s)':<58}"
          f"{f['http_multi']['mb_s']:>11.1f}{f['http_single']['mb_s']:>11.1f}")
    print(f"{'episode transfer, DDS chunks (MB/s)':<58}"
          f"{f['dds_multi']['mb_s']:>11.1f}{f['dds_single']['mb_s']:>11.1f}")
    print(f"{'weights on /model/checkpoint, late joiner (s)':<58}"
          f"{f['weights_multi']['seconds']:>11.2f}{f['weights_single']['seconds']:>11.2f}")
    for name in ('http_cut', 'dds_cut', 'http_long_cut', 'dds_long_cut'):
        r = f[name]
        what = f'{name} (link cut {r["cut_s"]:g} s at 20 %): intact, total s'
        print(f"{what:<58}{r['intact']!s:>11}{r['seconds']:>11.1f}")
    print(f"episode {f['episode_mb']:.1f} MB; weights {f['weights_multi']['mb']:.1f} MB; "
          f"tiny policy, sync_every {args.sync_every}")
    print(json.dumps(_rounded({'bench': 'multihost', 'sync_every': args.sync_every,
                               'loop_multi_median_s': med['multi'],
                               'loop_single_median_s': med['single'], **f})))


def _rounded(value: Any) -> Any:
    """Floats to 3 decimals (NaN: null), in nested dicts and lists."""
    if isinstance(value, float):
        return None if value != value else round(value, 3)
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_rounded(v) for v in value]
    return value


if __name__ == '__main__':
    os.environ.setdefault('PYTHONUNBUFFERED', '1')
    main()
