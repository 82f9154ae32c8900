"""Phone bridge throughput: N simulated phones (30 Hz 640×480 JPEG, 60 Hz poses) → DDS.

For N = 1, 2, 4, 8, 12, 16, 24 the bridge runs in this process; the phones (reference
client) and a DDS subscriber that counts every image run as two child processes. A run has
zero drops when the subscriber got every image every phone sent; it keeps up (real time)
when besides that the images' phone → subscriber p95 stays within REALTIME_P95_MS (and did
for every smaller N).

Per frame, the bridge's overhead is the time from the WebSocket receive (``recv``
returned) to the last publish of that frame returning: decode, checks, clock mapping,
ARKit → world, message adapters and the rclpy publish calls (which, with a matched
reliable subscriber, include the DDS write). The baseline is a bare websockets echo server
fed the same bytes at the same rate in the same run, timed from receive to its ``send``
returning.

    .venv/bin/python bench/bridge_throughput.py [--seconds 6] [--max-phones 24]

Prints a table, then one JSON line.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import secrets
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

REALTIME_P95_MS = 50.0
"""A run keeps up when, besides losing nothing, images reach the subscriber this fast
(p95, phone send → DDS callback): beyond it frames queue up somewhere (the bridge's socket
backlog or the phones' own process) and arrive late rather than never."""
FRAME_HZ = 60          # poses
IMAGE_EVERY = 2        # every second frame carries a JPEG: 30 Hz
POSE = (0.1, 1.2, -0.3, 0.0, 0.0, 0.0, 1.0)


def make_jpeg() -> bytes:
    """A 640×480 JPEG of blurred noise, about 80 KB."""
    import cv2

    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 255, (480, 640, 3), dtype=np.uint8), (0, 0), 1.35)
    ok, buf = cv2.imencode('.jpg', img, [cv2.IMWRITE_JPEG_QUALITY, 86])
    assert ok
    return bytes(buf)


# ---- child: phones ------------------------------------------------------------------------

async def _phones(url: str, token: str, n: int, seconds: float, settle: float,
                  echo: bool) -> dict[str, Any]:
    from robopocket_ros.domain.camera import CameraModel
    from robopocket_ros.phone import PhoneClient
    from robopocket_ros.protocol import Frame, encode

    jpeg = make_jpeg()
    camera = CameraModel('fisheye', 640, 480, 300.0, 300.0, 320.0, 240.0, (0.0,) * 4)
    images = [0] * n
    if echo:
        from websockets.asyncio.client import connect

        sockets = [await connect(url, max_size=None, compression=None) for _ in range(n)]

        async def drain(ws: Any) -> None:
            async for _ in ws:
                pass
        drains = [asyncio.create_task(drain(ws)) for ws in sockets]
    else:
        phones = [PhoneClient(url, token, f'pocket_{i}', camera) for i in range(n)]
        for p in phones:
            await p.connect()
    await asyncio.sleep(settle)

    async def run(i: int) -> None:
        period = 1.0 / FRAME_HZ
        start = time.monotonic() + i * period / n
        k = 0
        while True:
            due = start + k * period
            if due - start > seconds:
                return
            await asyncio.sleep(max(0.0, due - time.monotonic()))
            image = jpeg if k % IMAGE_EVERY == 0 else None
            if echo:
                data = encode(Frame(k + 1, time.time_ns(), POSE, 'normal', 100, 0.04, image))
                await sockets[i].send(data)
            else:
                await phones[i].send_frame(POSE, gripper_width=0.04, image=image,
                                           features=100)
            if image is not None:
                images[i] += 1
            k += 1

    await asyncio.gather(*(run(i) for i in range(n)))
    await asyncio.sleep(1.0)
    if echo:
        for ws in sockets:
            await ws.close()
        for d in drains:
            d.cancel()
    else:
        for p in phones:
            await p.close()
    return {'images': images, 'jpeg_bytes': len(jpeg)}


# ---- child: subscriber ----------------------------------------------------------------------

def _subscriber(n: int, duration: float) -> dict[str, Any]:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import CompressedImage

    from robopocket_ros.nodes.kit.qos import RECORD_SUB

    rclpy.init()
    node = rclpy.create_node('bench_counter')
    counts = [0] * n
    latency: list[float] = []

    def make(i: int) -> Any:
        def on(msg: CompressedImage) -> None:
            counts[i] += 1
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            latency.append((time.time_ns() - stamp) / 1e6)
        return on
    for i in range(n):
        node.create_subscription(CompressedImage, f'/pocket_{i}/camera/image/compressed',
                                 make(i), RECORD_SUB)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print('ready', flush=True)
    end = time.monotonic() + duration
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    node.destroy_node()
    rclpy.shutdown()
    return {'counts': counts, 'latency_ms': latency}


# ---- parent ---------------------------------------------------------------------------------

def _child(role: str, **kwargs: Any) -> subprocess.Popen[str]:
    args = [sys.executable, __file__, '--role', role]
    for key, value in kwargs.items():
        args += [f'--{key.replace("_", "-")}', str(value)]
    return subprocess.Popen(args, stdout=subprocess.PIPE, text=True, env=dict(os.environ))


def _result(proc: subprocess.Popen[str], timeout: float) -> dict[str, Any]:
    out, _ = proc.communicate(timeout=timeout)
    lines = [line for line in out.splitlines() if line.startswith('{')]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f'child failed ({proc.returncode}): {out[-2000:]}')
    result: dict[str, Any] = json.loads(lines[-1])
    return result


class EchoServer:
    """A bare websockets echo server in its own thread, timing receive → send returned."""

    def __init__(self) -> None:
        self.times_ms: list[float] = []
        self.port = 0
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self._thread.start()
        self._ready.wait(10)

    async def _main(self) -> None:
        from websockets.asyncio.server import serve

        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()

        async def echo(ws: Any) -> None:
            async for data in ws:
                rx = time.perf_counter_ns()
                await ws.send(data)
                self.times_ms.append((time.perf_counter_ns() - rx) / 1e6)

        async with serve(echo, '127.0.0.1', 0, max_size=None, compression=None,
                         ping_interval=None) as server:
            self.port = int(next(iter(server.sockets)).getsockname()[1])
            self._ready.set()
            await self._stop.wait()

    def close(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(5)


def _bridge(token: str) -> tuple[Any, Any, list[tuple[float, float]], threading.Thread,
                               threading.Event]:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from robopocket_ros.nodes.phone_bridge import PhoneBridgeNode

    overhead_ms: list[tuple[float, float]] = []

    class TimedBridge(PhoneBridgeNode):
        def frame(self, info: Any, frame: Any) -> None:
            start = time.time_ns()
            super().frame(info, frame)
            end = time.time_ns()
            overhead_ms.append(((end - frame.received_ns) / 1e6, (end - start) / 1e6))

    rclpy.init()
    node = TimedBridge(parameter_overrides=[
        Parameter('bridge.host', value='127.0.0.1'), Parameter('bridge.port', value=0),
        Parameter('bridge.token', value=token)])
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    return node, executor, overhead_ms, thread, stop


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float('nan')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--role', default='parent', choices=('parent', 'phones', 'subscriber'))
    parser.add_argument('--url', default='')
    parser.add_argument('--token', default='')
    parser.add_argument('--n', type=int, default=1)
    parser.add_argument('--seconds', type=float, default=6.0)
    parser.add_argument('--settle', type=float, default=3.0)
    parser.add_argument('--duration', type=float, default=0.0)
    parser.add_argument('--echo', type=int, default=0)
    parser.add_argument('--max-phones', type=int, default=24)
    args = parser.parse_args()
    if args.role == 'phones':
        print(json.dumps(asyncio.run(_phones(args.url, args.token, args.n, args.seconds,
                                             args.settle, bool(args.echo)))))
        return
    if args.role == 'subscriber':
        print(json.dumps(_subscriber(args.n, args.duration)))
        return

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + secrets.randbelow(100)))
    token = secrets.token_urlsafe(12)
    import rclpy

    node, executor, overhead_ms, spinner, stop = _bridge(token)
    echo = EchoServer()
    ladder = [n for n in (1, 2, 4, 8, 12, 16, 24, 32) if n <= args.max_phones]
    rows: list[dict[str, Any]] = []
    best = 0
    realtime = 0
    keeping_up = True
    jpeg_bytes = 0
    try:
        for n in ladder:
            overhead_ms.clear()
            echo.times_ms.clear()
            duration = args.settle + args.seconds + 6.0
            sub = _child('subscriber', n=n, duration=duration)
            assert sub.stdout is not None
            sub.stdout.readline()                       # 'ready'
            phones = _child('phones', url=node.server.url, token=token, n=n,
                            seconds=args.seconds, settle=args.settle)
            try:
                sent = _result(phones, duration + 30)
            except RuntimeError as exc:      # the bridge closed overloaded phones (4010)
                sub.kill()
                sub.communicate()
                print(f'N={n:3d} failed: {str(exc).strip().splitlines()[-1]}', flush=True)
                rows.append({'phones': n, 'failed': True})
                break
            got = _result(sub, duration + 30)
            bridge_ms = [total for total, _ in overhead_ms]
            publish_ms = [pub for _, pub in overhead_ms]
            echo_phones = _child('phones', url=f'ws://127.0.0.1:{echo.port}/', token='', n=n,
                                 seconds=min(3.0, args.seconds), settle=0.5, echo=1)
            _result(echo_phones, 60)
            echo_ms = list(echo.times_ms)
            jpeg_bytes = sent['jpeg_bytes']
            dropped = sum(sent['images']) - sum(got['counts'])
            row = {'phones': n, 'images_sent': sum(sent['images']), 'dropped': dropped,
                   'bridge_p50_ms': _pct(bridge_ms, 50), 'bridge_p95_ms': _pct(bridge_ms, 95),
                   'publish_p50_ms': _pct(publish_ms, 50),
                   'publish_p95_ms': _pct(publish_ms, 95),
                   'echo_p50_ms': _pct(echo_ms, 50), 'echo_p95_ms': _pct(echo_ms, 95),
                   'e2e_p50_ms': _pct(got['latency_ms'], 50),
                   'e2e_p95_ms': _pct(got['latency_ms'], 95)}
            rows.append(row)
            print(f"N={n:3d} sent {row['images_sent']:5d} dropped {dropped:4d}  "
                  f"bridge {row['bridge_p50_ms']:.3f}/{row['bridge_p95_ms']:.3f} ms  "
                  f"echo {row['echo_p50_ms']:.3f}/{row['echo_p95_ms']:.3f} ms", flush=True)
            if dropped != 0:
                break
            best = n
            keeping_up = keeping_up and row['e2e_p95_ms'] <= REALTIME_P95_MS
            if keeping_up:
                realtime = n
    finally:
        echo.close()
        stop.set()
        spinner.join(5)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()

    print()
    print('| phones | images sent | dropped | bridge recv→published p50 / p95 ms | '
          'of which adapters + publish calls | bare echo recv→sent p50 / p95 ms | '
          'phone→subscriber p50 / p95 ms |')
    print('|---|---|---|---|---|---|---|')
    for r in rows:
        if r.get('failed'):
            print(f"| {r['phones']} | – | sessions closed: overloaded | | | |")
            continue
        print(f"| {r['phones']} | {r['images_sent']} | {r['dropped']} | "
              f"{r['bridge_p50_ms']:.3f} / {r['bridge_p95_ms']:.3f} | "
              f"{r['publish_p50_ms']:.3f} / {r['publish_p95_ms']:.3f} | "
              f"{r['echo_p50_ms']:.3f} / {r['echo_p95_ms']:.3f} | "
              f"{r['e2e_p50_ms']:.2f} / {r['e2e_p95_ms']:.2f} |")
    if best == 0:
        raise SystemExit('not even one phone streamed without drops')
    at = next(r for r in rows if r['phones'] == (realtime or best))
    print(json.dumps({
        'bench': 'bridge_throughput', 'max_phones_zero_drop': best,
        'max_phones_realtime': realtime, 'jpeg_bytes': jpeg_bytes,
        'bridge_p50_ms': round(at['bridge_p50_ms'], 4),
        'bridge_p95_ms': round(at['bridge_p95_ms'], 4),
        'publish_p95_ms': round(at['publish_p95_ms'], 4),
        'echo_p50_ms': round(at['echo_p50_ms'], 4), 'echo_p95_ms': round(at['echo_p95_ms'], 4),
        'e2e_p95_ms': round(at['e2e_p95_ms'], 3), 'at_phones': at['phones'],
        'ladder': [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()}
                   for r in rows],
    }))


if __name__ == '__main__':
    main()
