"""A reference phone as its own process (run inside the bridge host's namespace), driven
one JSON line at a time on stdin, answering one JSON line each on stdout.

It streams still frames at ``RATE_HZ`` from connect to exit (a phone in use never stops)
and notes every foresight's model version and every ``model`` message. Commands::

    {"cmd": "record", "frames": N}     a correction of N frames (the stream pauses for it)
                                       -> {"episode", "status", "frames", "sent",
                                           "stopped_at"}
    {"cmd": "foresight", "not": [V, ...], "within": S}
                                       the first foresight whose model is not in the list
                                       -> {"version", "wait_s"} or {"error"}
    {"cmd": "count", "seconds": S}     foresights and frames over the next S seconds
                                       -> {"foresights", "frames", "models"}
    {"cmd": "history", "since": T}     -> {"foresights": [[time, model version], ...]}

Times are time.time() (one clock for every namespace of the machine).

    python test/netns_phone.py ws://127.0.0.1:8765/v1 TOKEN DEVICE

:class:`PhoneProcess` starts it on a host and asks it.
"""

from __future__ import annotations

import asyncio
import json
import queue
import subprocess
import sys
import threading
import time
from typing import Any

from netns import Host

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.phone import PhoneClient, PhoneClientError, connect_retrying
from robopocket_ros.protocol import Foresight, Model

CAMERA = CameraModel('fisheye', 640, 480, 300.0, 300.0, 320.0, 240.0, (0.1, 0.01, 0.0, 0.0))
RATE_HZ = 10.0
STILL = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


class Phone:
    """The phone's state: its client, the stream, what it heard."""

    def __init__(self, client: PhoneClient) -> None:
        self.client = client
        self.send_lock = asyncio.Lock()
        self.frames = 0
        self.foresights: list[tuple[float, str | None]] = []
        self.models: list[str | None] = []
        client.on('foresight', self._foresight)
        client.on('model', self._model)

    def _foresight(self, message: Any) -> None:
        assert isinstance(message, Foresight)
        self.foresights.append((time.time(), message.model_version))

    def _model(self, message: Any) -> None:
        assert isinstance(message, Model)
        self.models.append(message.version)

    async def stream(self) -> None:
        while True:
            async with self.send_lock:
                await self.client.send_frame(STILL, gripper_width=0.04)
                self.frames += 1
            await asyncio.sleep(1 / RATE_HZ)

    async def record(self, frames: int) -> dict[str, Any]:
        phone = self.client
        async with self.send_lock:
            episode = await phone.start_episode(kind='correction', task='multihost',
                                                retry_until_recording=True)
            for i in range(frames):
                await phone.send_frame((0.005 * i, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
                                       gripper_width=0.04 - 0.0005 * i)
                self.frames += 1
                await asyncio.sleep(1 / RATE_HZ)
            await phone.stop_episode(episode, kind='correction')
            stopped_at = time.time()
        while True:
            ack = await asyncio.wait_for(phone.episode_ack.get(), 30)
            if ack.episode == episode and ack.action == 'stop':
                return {'episode': episode, 'status': ack.status, 'frames': ack.frames,
                        'sent': frames, 'stopped_at': stopped_at}

    async def foresight(self, exclude: list[str | None], timeout: float) -> dict[str, Any]:
        start = time.time()
        seen = len(self.foresights)
        while time.time() - start < timeout:
            for at, version in self.foresights[seen:]:
                if version not in exclude:
                    return {'version': version, 'wait_s': at - start}
            seen = len(self.foresights)
            await asyncio.sleep(0.05)
        return {'error': f'no foresight from a model other than {exclude} in {timeout} s'}

    async def count(self, seconds: float) -> dict[str, Any]:
        foresights, frames, models = len(self.foresights), self.frames, len(self.models)
        await asyncio.sleep(seconds)
        return {'foresights': len(self.foresights) - foresights,
                'frames': self.frames - frames, 'models': self.models[models:]}


async def _connect(url: str, token: str, device: str, deadline_s: float = 60.0
                   ) -> PhoneClient:
    return await connect_retrying(lambda: PhoneClient(url, token, device, CAMERA), deadline_s)


class PhoneProcess:
    """This script running on ``host``; ``ask`` sends one command and returns its answer
    (AssertionError on an error answer, or none within ``timeout``)."""

    def __init__(self, host: Host, token: str, device: str, port: int = 8765) -> None:
        self.proc = host.python(
            ['test/netns_phone.py', f'ws://127.0.0.1:{port}/v1', token, device], 'phone',
            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        assert self._answer(90.0) == {'ready': True}

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line.decode())

    def _answer(self, timeout: float) -> dict[str, Any]:
        try:
            answer: dict[str, Any] = json.loads(self._lines.get(timeout=timeout))
        except queue.Empty:
            raise AssertionError(f'the phone process answered nothing in {timeout:g} s '
                                 f'(exit code {self.proc.poll()}; see phone.log)') from None
        return answer

    def ask(self, timeout: float = 120.0, **command: Any) -> dict[str, Any]:
        """Send ``command``; its answer."""
        assert self.proc.stdin is not None
        self.proc.stdin.write((json.dumps(command) + '\n').encode())
        self.proc.stdin.flush()
        answer = self._answer(timeout)
        assert 'error' not in answer, answer
        return answer

    def foresight(self, exclude: list[str | None], within: float) -> dict[str, Any]:
        """The first foresight from a model not in ``exclude`` (None: no model)."""
        return self.ask(within + 10.0, cmd='foresight', within=within, **{'not': exclude})

    def record(self, frames: int = 20) -> dict[str, Any]:
        """A correction, saved whole by the writer (asserted)."""
        answer = self.ask(cmd='record', frames=frames)
        assert (answer['status'], answer['frames']) == ('saved', answer['sent']), answer
        return answer

    def close(self) -> int:
        """End it (stdin closes); its exit code."""
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        return self.proc.wait(10)


def _say(answer: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(answer) + '\n')
    sys.stdout.flush()


async def main(url: str, token: str, device: str) -> None:
    """Connect, stream, answer commands until stdin closes."""
    phone = Phone(await _connect(url, token, device))
    streaming = asyncio.create_task(phone.stream())
    _say({'ready': True})
    loop = asyncio.get_running_loop()
    try:
        while line := await loop.run_in_executor(None, sys.stdin.readline):
            command = json.loads(line)
            try:
                if command['cmd'] == 'record':
                    _say(await phone.record(int(command['frames'])))
                elif command['cmd'] == 'foresight':
                    _say(await phone.foresight(command['not'], float(command['within'])))
                elif command['cmd'] == 'history':
                    _say({'foresights': [f for f in phone.foresights
                                         if f[0] >= float(command['since'])]})
                elif command['cmd'] == 'count':
                    _say(await phone.count(float(command['seconds'])))
                else:
                    _say({'error': f'unknown command {command!r}'})
            except (PhoneClientError, TimeoutError) as exc:
                _say({'error': repr(exc)})
    finally:
        streaming.cancel()
        await phone.client.close()


if __name__ == '__main__':
    asyncio.run(main(*sys.argv[1:4]))
