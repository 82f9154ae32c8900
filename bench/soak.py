"""Soak: two phones streaming for minutes through the bridge into the dataset writer.

The phone bridge and the dataset writer run as separate processes under a ``Supervisor``
(as ``robopocket up`` starts them). Two reference clients (``pocket_a``, ``pocket_b``)
stream 30 Hz frames with a 640×480 JPEG each and record consecutive takes of ``--take-s``
seconds; a DDS subscriber in a child process takes every ``/<device>/tcp_pose`` and
measures the end-to-end frame latency (receive time minus the header stamp, the phone's
stamp mapped into server time: phone → bridge → DDS). Every 10 s the bridge's and the
writer's RSS are read from /proc. Each take is read back from the data root (frames saved
against frames sent).

Flat (issue 11): RSS end ≤ start × 1.1 + 20 MB, and latency p95 in the last minute ≤ p95 in
the first minute × 1.5 + 2 ms (the 2 ms absorb scheduling noise at millisecond latencies).
"Start" is the RSS 30 s into streaming (after the first allocations) and the latency of the
first minute; "end" the last RSS sample and the last minute's latency.

    .venv/bin/python bench/soak.py [--minutes 10] [--take-s 60]

Prints a table, then one JSON line.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
from hostile import (  # noqa: E402
    System,
    connect_phone,
    free_port,
    make_jpeg,
    saved_take,
    start_take,
    stop_take,
    stream,
)

DEVICES = ('pocket_a', 'pocket_b')
RSS_PERIOD_S = 10.0
RSS_START_S = 30.0
WARMUP_S = 10.0
"""The first seconds (sessions opening, DDS matching, clock sync) are left out of the
latency minutes and reported apart."""


# ---- child: the DDS subscriber ----------------------------------------------------------------

def subscriber(devices: list[str], seconds: float) -> None:
    """Print 'ready'; when stdin closes (or after ``seconds``) one JSON line: per device,
    [[rx_ns, latency ms]]."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor

    from robopocket_ros.nodes.kit.qos import RECORD_SUB

    rclpy.init()
    node = rclpy.create_node('bench_soak_latency')
    got: dict[str, list[tuple[int, float]]] = {d: [] for d in devices}

    def make(device: str) -> Any:
        def on(msg: PoseStamped) -> None:
            rx = time.time_ns()
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            got[device].append((rx, round((rx - stamp) / 1e6, 3)))
        return on
    for device in devices:
        node.create_subscription(PoseStamped, f'/{device}/tcp_pose', make(device), RECORD_SUB)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop = threading.Event()

    def wait_for_eof() -> None:
        sys.stdin.read()
        stop.set()
    threading.Thread(target=wait_for_eof, daemon=True).start()
    print('ready', flush=True)
    end = time.monotonic() + seconds
    while time.monotonic() < end and not stop.is_set():
        executor.spin_once(timeout_sec=0.05)
    node.destroy_node()  # type: ignore[no-untyped-call]
    rclpy.shutdown()
    print(json.dumps(got))


# ---- parent -------------------------------------------------------------------------------------

class RssLog:
    """(seconds since start, bridge MB, writer MB) every RSS_PERIOD_S, in a thread."""

    def __init__(self, system: System) -> None:
        self._system = system
        self.t0 = time.monotonic()
        self.samples: list[tuple[float, float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        rss = self._system.rss()
        self.samples.append((round(time.monotonic() - self.t0, 1), round(rss['bridge'], 1),
                             round(rss['writer'], 1)))

    def _run(self) -> None:
        self._sample()
        while not self._stop.wait(RSS_PERIOD_S):
            self._sample()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self._sample()


async def record_takes(system: System, device: str, jpeg: bytes, seconds: float,
                       take_s: float, offset_s: float) -> list[dict[str, Any]]:
    """Consecutive takes of ``take_s`` for ``seconds`` from one phone; each read back."""
    await asyncio.sleep(offset_s)
    phone = await connect_phone(system.url, device)
    end = time.monotonic() + seconds - offset_s
    takes: list[dict[str, Any]] = []
    try:
        while time.monotonic() < end - 5.0 and phone.connected:
            episode, _ = await start_take(phone, 'soak')
            sent = [0]
            length = min(take_s, end - time.monotonic())
            await stream(phone, jpeg, lambda: False, length, sent)
            stopped = await stop_take(phone, episode)
            saved = await asyncio.to_thread(saved_take, system.data, episode, device)
            takes.append({'device': device, 'sent': sent[0], 'saved': saved['frames'],
                          'images': saved['images'], 'status': saved['status'],
                          'reason': saved['reason'][:120], 'ack_s': stopped['ack_s']})
            print(f'{device} take {len(takes)}: sent {sent[0]} saved {saved["frames"]} '
                  f'{saved["status"]} (ack {stopped["ack_s"]} s)', flush=True)
    finally:
        closed = (phone.close_code, phone.close_reason[:60]) if not phone.connected else None
        await phone.close()
    if closed:
        takes.append({'device': device, 'closed': closed})
    return takes


def window(lat: list[tuple[int, float]], lo_ns: int, hi_ns: int) -> dict[str, float]:
    """p50 / p95 / max latency (ms) of the messages received in [lo, hi)."""
    values = np.asarray([ms for rx, ms in lat if lo_ns <= rx < hi_ns], dtype=np.float64)
    if not len(values):
        return {'n': 0, 'p50': float('nan'), 'p95': float('nan'), 'max': float('nan')}
    return {'n': len(values), 'p50': round(float(np.percentile(values, 50)), 2),
            'p95': round(float(np.percentile(values, 95)), 2),
            'max': round(float(values.max()), 2)}


async def soak(system: System, seconds: float, take_s: float) -> list[dict[str, Any]]:
    jpeg = make_jpeg()
    results = await asyncio.gather(*(
        record_takes(system, device, jpeg, seconds, take_s, offset_s=1.5 * i)
        for i, device in enumerate(DEVICES)))
    return [take for takes in results for take in takes]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--minutes', type=float, default=10.0)
    parser.add_argument('--take-s', type=float, default=60.0)
    parser.add_argument('--role', default='parent', help=argparse.SUPPRESS)
    parser.add_argument('--seconds', type=float, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == 'sub':
        subscriber(list(DEVICES), args.seconds)
        return
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + secrets.randbelow(100)))
    seconds = args.minutes * 60.0
    tmp = Path(tempfile.mkdtemp(prefix='bench-soak-'))
    system = System(tmp, free_port())
    system.supervisor.start()
    sub = subprocess.Popen([sys.executable, __file__, '--role', 'sub', '--seconds',
                            str(seconds + 120.0)], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        assert sub.stdout is not None
        if sub.stdout.readline().strip() != 'ready':
            raise RuntimeError('the latency subscriber did not start')
        initial = system.rss()
        rss = RssLog(system)
        t0_ns = time.time_ns()
        takes = asyncio.run(soak(system, seconds, args.take_s))
        end_ns = time.time_ns()
        rss.close()
        logs = system.log_bytes()
    finally:
        codes = system.supervisor.stop()
    out, _ = sub.communicate(timeout=60)   # closing its stdin asks for its figures
    shutil.rmtree(tmp, ignore_errors=True)
    report(args, takes, rss, initial, out, t0_ns, end_ns, logs, codes)


def report(args: argparse.Namespace, takes: list[dict[str, Any]], rss: RssLog,
           initial: dict[str, float], out: str, t0_ns: int, end_ns: int, logs: int,
           codes: dict[str, int]) -> None:
    lines = [line for line in out.splitlines() if line.startswith('{')]
    latency: dict[str, list[tuple[int, float]]] = json.loads(lines[-1]) if lines else {}
    every = [pair for pairs in latency.values() for pair in pairs]
    minute = 60 * 10**9
    warm_ns = t0_ns + round(WARMUP_S * 1e9)
    warmup = window(every, t0_ns, warm_ns)
    span = end_ns - warm_ns
    per_minute = [window(every, warm_ns + m * minute, min(end_ns, warm_ns + (m + 1) * minute))
                  for m in range(max(1, int(np.ceil(span / minute))))]
    first, last = per_minute[0], per_minute[-1]
    if last['n'] < 300 and len(per_minute) > 1:     # a short tail minute: take the last full
        last = window(every, end_ns - minute, end_ns)
    start_rss = next((s for s in rss.samples if s[0] >= RSS_START_S), rss.samples[0])
    end_rss = rss.samples[-1]
    flat_bridge = end_rss[1] <= start_rss[1] * 1.1 + 20
    flat_writer = end_rss[2] <= start_rss[2] * 1.1 + 20
    flat_latency = last['p95'] <= first['p95'] * 1.5 + 2.0
    complete = [t for t in takes if 'sent' in t]
    all_saved = all(t['status'] == 'complete' and t['sent'] == t['saved'] for t in complete)
    print()
    print(f'soak: {len(DEVICES)} phones × {args.minutes:g} min, 30 Hz with JPEG, takes of '
          f'{args.take_s:g} s; exit codes {codes}; nodes logged {logs / 1e6:.2f} MB')
    print(f'{"take":22s} {"sent":>6s} {"saved":>6s} {"images":>6s} {"status":10s} ack s')
    numbers: dict[str, int] = {}
    for t in takes:
        if 'sent' not in t:
            print(f'{t["device"]:22s} session closed: {t["closed"]}')
            continue
        numbers[t['device']] = numbers.get(t['device'], 0) + 1
        label = f'{t["device"]} #{numbers[t["device"]]}'
        print(f'{label:22s} {t["sent"]:6d} {t["saved"]:6d} {t["images"]:6d} '
              f'{t["status"]:10s} {t["ack_s"]}  {t["reason"]}')
    print(f'latency phone → DDS subscriber (/<device>/tcp_pose), per minute after the first '
          f'{WARMUP_S:g} s (those: n {warmup["n"]}, p95 {warmup["p95"]} ms, max '
          f'{warmup["max"]} ms)')
    print(f'{"minute":>6s} {"msgs":>6s} {"p50 ms":>7s} {"p95 ms":>7s} {"max ms":>7s}')
    for m, w in enumerate(per_minute):
        print(f'{m + 1:6d} {w["n"]:6d} {w["p50"]:7.2f} {w["p95"]:7.2f} {w["max"]:7.2f}')
    print(f'{"t s":>6s} {"bridge MB":>10s} {"writer MB":>10s}   (before the phones: bridge '
          f'{initial["bridge"]:.0f}, writer {initial["writer"]:.0f})')
    step = max(1, len(rss.samples) // 12)
    for i, (at_s, bridge_mb, writer_mb) in enumerate(rss.samples):
        if i % step == 0 or i == len(rss.samples) - 1:
            print(f'{at_s:6.0f} {bridge_mb:10.1f} {writer_mb:10.1f}')
    print(f'flat: bridge RSS {start_rss[1]:.0f} → {end_rss[1]:.0f} MB '
          f'{"yes" if flat_bridge else "NO"}; writer RSS {start_rss[2]:.0f} → {end_rss[2]:.0f}'
          f' MB {"yes" if flat_writer else "NO"}; p95 latency {first["p95"]:.2f} → '
          f'{last["p95"]:.2f} ms {"yes" if flat_latency else "NO"}; every take saved with '
          f'every frame: {"yes" if all_saved else "NO"}')
    print(json.dumps({
        'bench': 'soak', 'minutes': args.minutes, 'phones': len(DEVICES),
        'take_s': args.take_s, 'takes': len(complete),
        'frames_sent': sum(t['sent'] for t in complete),
        'frames_saved': sum(t['saved'] for t in complete),
        'all_takes_complete': all_saved, 'sessions_closed': len(takes) - len(complete),
        'bridge_rss_mb': {'initial': round(initial['bridge'], 1), 'start': start_rss[1],
                          'end': end_rss[1]},
        'writer_rss_mb': {'initial': round(initial['writer'], 1), 'start': start_rss[2],
                          'end': end_rss[2]},
        'latency_ms': {'start_p50': first['p50'], 'start_p95': first['p95'],
                       'end_p50': last['p50'], 'end_p95': last['p95'],
                       'per_minute_p95': [w['p95'] for w in per_minute],
                       'warmup': warmup},
        'rss_samples': rss.samples, 'log_mb': round(logs / 1e6, 3),
        'flat': {'bridge_rss': flat_bridge, 'writer_rss': flat_writer,
                 'latency': flat_latency},
        'exit_codes': codes,
    }))


if __name__ == '__main__':
    main()
