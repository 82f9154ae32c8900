"""A rig take: how closely the two arms' frames line up in the recorded bag.

The phone bridge and the dataset writer run as separate processes under a ``Supervisor``
(as ``robopocket up`` starts them). Two reference clients are the left and right arm of
one rig (hello ``rig`` ``bench``, ``arm`` left / right); their clocks are offset from the
server's (and from each other) by known amounts, and each ping and pong is delayed by
10 ± ``--jitter-ms`` ms (a jittery Wi-Fi link). Both stream 30 Hz frames with a 640×480
JPEG, captured at the same instants (each stamped by its own clock). The left phone
starts a rig take, the right phone stops it after ``--seconds``; the saved episode is
read back and each left frame is paired with the nearest right frame
(``robopocket_ros.dataset.reading.pairing``). Goal: the largest pairing offset within the
clock-sync bound, 5 ms (the paper's).

    .venv/bin/python bench/rig_take.py [--seconds 10] [--left-offset-s 3.7]
        [--right-offset-s -1.25] [--jitter-ms 10]

Prints a table, then one JSON line.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import secrets
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
from hostile import CAMERA, TOKEN, System, free_port, make_jpeg, start_take  # noqa: E402

from robopocket_ros.dataset import DataRoot, EpisodeReader  # noqa: E402
from robopocket_ros.dataset.reading.pairing import rig_frame_pairs  # noqa: E402
from robopocket_ros.domain.events import Arm  # noqa: E402
from robopocket_ros.phone import PhoneClient, connect_retrying  # noqa: E402

RIG = 'bench'
ARMS: dict[str, Arm] = {'pocket_left': 'left', 'pocket_right': 'right'}
FRAME_HZ = 30.0
SYNC_S = 2.5
"""Streaming before the take: the clock-sync burst (2 s) and the writer finding the topics."""
BOUND_MS = 5.0


async def connect(url: str, device: str, offset_ns: int, jitter_s: float,
                  rng: random.Random) -> PhoneClient:
    """One arm's phone with an offset clock and a jittery link."""
    def link() -> float:
        return 0.010 + rng.uniform(-jitter_s, jitter_s)
    return await connect_retrying(lambda: PhoneClient(
        url, TOKEN, device, CAMERA, rig=RIG, arm=ARMS[device], clock_offset_ns=offset_ns,
        link_delay=link if jitter_s else None))


async def stream(phones: list[PhoneClient], jpeg: bytes, stop: asyncio.Event,
                 sent: dict[str, int]) -> None:
    """Frames at 30 Hz from every phone, captured at the same instants, until ``stop``."""
    start = time.monotonic()
    k = 0
    while not stop.is_set():
        await asyncio.sleep(max(0.0, start + k / FRAME_HZ - time.monotonic()))
        instant = time.time_ns()
        for p in phones:
            await p.send_frame((0.001 * (k % 500), 1.2, -0.3, 0.0, 0.0, 0.0, 1.0),
                               gripper_width=0.04, image=jpeg, features=100,
                               stamp_ns=instant + p.clock_offset_ns)
            sent[p.hello.device] += 1
        k += 1


async def take(url: str, data: Path, args: argparse.Namespace) -> dict[str, Any]:
    rng = random.Random(7)
    offsets = {'pocket_left': round(args.left_offset_s * 1e9),
               'pocket_right': round(args.right_offset_s * 1e9)}
    left, right = [await connect(url, d, offsets[d], args.jitter_ms / 1e3, rng)
                   for d in ARMS]
    stop = asyncio.Event()
    sent = {d: 0 for d in ARMS}
    streaming = asyncio.create_task(stream([left, right], make_jpeg(), stop, sent))
    try:
        await asyncio.sleep(SYNC_S)
        episode, starts = await start_take(left, task='rig')
        await asyncio.sleep(args.seconds)
        assert right.recording == episode, (right.recording, episode)
        await right.stop_episode(episode)
        async with asyncio.timeout(30):
            while True:
                ack = await right.episode_ack.get()
                if ack.episode == episode and ack.action == 'stop':
                    break
    finally:
        stop.set()
        await streaming
        for p in (left, right):
            await p.close()
    (record,) = [r for r in DataRoot(data).episodes() if r.meta.client_episode == episode]
    with EpisodeReader(record) as reader:
        pairs = rig_frame_pairs(reader)
        frames = {d: len(reader.frames(d, images=False)) for d in record.meta.devices}
    p50, p95, worst = pairs.percentiles_ms(50, 95, 100)
    return {'status': record.meta.status, 'reason': record.meta.reason, 'starts': starts,
            'ack': {'status': ack.status, 'frames': ack.frames, 'device': ack.device},
            'devices': list(record.meta.devices), 'frames': frames, 'sent_total': sent,
            'pairs': len(pairs.left_ns), 'pairing_ms': {
                'p50': round(p50, 3), 'p95': round(p95, 3), 'max': round(worst, 3)},
            'mean_offset_ms': round(float(pairs.offsets_ns.mean()) / 1e6, 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--seconds', type=float, default=10.0, help='length of the take (s)')
    parser.add_argument('--left-offset-s', type=float, default=3.7,
                        help="the left phone's clock minus the server's (s)")
    parser.add_argument('--right-offset-s', type=float, default=-1.25,
                        help="the right phone's clock minus the server's (s)")
    parser.add_argument('--jitter-ms', type=float, default=10.0,
                        help='one-way ping/pong delay 10 ms ± this (0: no delay)')
    parser.add_argument('--keep', action='store_true', help='keep the data and logs')
    args = parser.parse_args()
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + secrets.randbelow(100)))
    tmp = Path(tempfile.mkdtemp(prefix='bench-rig-take-'))
    system = System(tmp, free_port())
    system.supervisor.start()
    try:
        result = asyncio.run(take(system.url, system.data, args))
    finally:
        codes = system.supervisor.stop()
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    met = result['status'] == 'complete' and result['pairing_ms']['max'] <= BOUND_MS
    pairing = result['pairing_ms']
    print(f'rig take of {args.seconds:g} s at {FRAME_HZ:g} Hz with images; phone clocks '
          f'{args.left_offset_s:+g} s (left) and {args.right_offset_s:+g} s (right) off the '
          f"server's, links 10 ± {args.jitter_ms:g} ms")
    print(f"{'status':<10} {'frames left / right':>20} {'pairs':>6} {'p50 ms':>8} "
          f"{'p95 ms':>8} {'max ms':>8} {'bound ms':>9}")
    print(f"{result['status']:<10} "
          f"{'{} / {}'.format(*result['frames'].values()):>20} {result['pairs']:>6} "
          f"{pairing['p50']:>8.3f} {pairing['p95']:>8.3f} {pairing['max']:>8.3f} "
          f'{BOUND_MS:>9.1f}')
    print(f'mean offset (right − left) {result["mean_offset_ms"]:+.3f} ms; exit codes {codes}; '
          f'goal met: {met}')
    print(json.dumps({'bench': 'rig_take', 'seconds': args.seconds,
                      'left_offset_s': args.left_offset_s,
                      'right_offset_s': args.right_offset_s, 'jitter_ms': args.jitter_ms,
                      **result, 'bound_ms': BOUND_MS, 'met': met, 'exit_codes': codes}))


if __name__ == '__main__':
    main()
