"""The fleet dashboard in real chromium: two phones streaming through the bridge, the
dataset writer, the trainer and the inference node live."""

from __future__ import annotations

import asyncio
import base64
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from bridge_rig import JPEG, TOKEN, phone, running_bridge
from conftest import free_port, wait_until
from dataset_helpers import line_episode, make_meta, write_episode
from playwright.sync_api import Browser, Page
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from test_online_training import SPEC, START
from web_browser import chromium, needs_chromium, open_page, playwright_session
from writer_rig import writer_node

from robopocket_ros.dataset import DataRoot
from robopocket_ros.dataset.reading.samples import SampleDataset
from robopocket_ros.nodes.inference import InferenceNode
from robopocket_ros.nodes.trainer import TrainerNode
from robopocket_ros.policy import DiffusionModel, Normalizer, PolicyConfig
from robopocket_ros.policy.checkpoint import Checkpoint

pytestmark = needs_chromium


@pytest.fixture(scope='module')
def browser() -> Iterator[Browser]:
    with playwright_session() as session, chromium(session) as b:
        yield b


CUT_OFF = """() => {
  const width = window.innerWidth;
  const cut = [];
  for (const el of document.querySelectorAll('#dash section *')) {
    const box = el.getBoundingClientRect();
    if (box.width === 0) continue;
    if (box.right > width + 1) cut.push(`${el.tagName.toLowerCase()}#${el.id}`);
  }
  return [document.documentElement.scrollWidth, cut.slice(0, 10)];
}"""
"""The page's scroll width and the elements past the right edge of the window."""


def _dashboard_status(page: Page) -> dict[str, Any]:
    result: dict[str, Any] = page.evaluate(
        'window.robopocketDashboard ? window.robopocketDashboard.status() : {}')
    return result


def _base(tmp_path: Path) -> Path:
    """A data root with one demo, and a small state policy trained on nothing."""
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    write_episode(root, make_meta('demo_a', start_ns=START, kind='demo', user='ana'),
                  line_episode('pocket_left', START, 60, images=False))
    config = PolicyConfig(observation=SPEC, down_dims=(16, 32), step_embed_dim=16, n_groups=4)
    stats = SampleDataset(root.episodes(), SPEC).stats()
    model = DiffusionModel(config)
    root.release()
    return Checkpoint(config, Normalizer.from_stats(stats), dict(model.state_dict()),
                      'dash-v1').save(tmp_path / 'base.ckpt')


class Phones:
    """Two reference clients streaming in a thread of their own until stopped; ana records
    and saves a demo, ben starts a correction and discards it."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.stop = threading.Event()
        self.takes_done = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            asyncio.run(self._stream())
        except BaseException as exc:  # reported by join()
            self.error = exc

    async def _stream(self) -> None:
        left = phone(self.port, device='pocket_left', user='ana')
        right = phone(self.port, device='pocket_right', user='ben')
        await left.connect()
        await right.connect()

        async def frames() -> None:
            k = 0
            while not self.stop.is_set():
                for p in (left, right):
                    await p.send_frame((0.001 * (k % 50), 0, 0, 0, 0, 0, 1),
                                       image=JPEG if k % 3 == 0 else None)
                k += 1
                await asyncio.sleep(1 / 30)

        streaming = asyncio.create_task(frames())
        episode = await left.start_episode(kind='demo', retry_until_recording=True)
        await asyncio.sleep(1.0)
        await left.stop_episode(episode)
        correction = await right.start_episode(kind='correction', retry_until_recording=True)
        await asyncio.sleep(0.3)
        await right.discard_episode(correction, kind='correction')
        self.takes_done.set()
        while not self.stop.is_set():
            await asyncio.sleep(0.1)
        streaming.cancel()
        await left.close()
        await right.close()

    def join(self) -> None:
        self.stop.set()
        self._thread.join(20)
        if self.error is not None:
            raise self.error


def _non_blank(page: Page, canvas: str) -> bool:
    url = page.evaluate(f"document.getElementById('{canvas}').toDataURL('image/png')")
    image = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(',', 1)[1]), np.uint8),
                         cv2.IMREAD_COLOR)
    return image is not None and len(np.unique(image.reshape(-1, 3), axis=0)) > 2


def test_the_dashboard_shows_the_fleet_its_takes_and_models(
        browser: Browser, ros_context: Context, executor: SingleThreadedExecutor,
        tmp_path: Path) -> None:
    base = _base(tmp_path)
    data = tmp_path / 'data'
    port = free_port()
    writer = writer_node(ros_context, data, status_period_s=0.5)
    trainer = TrainerNode(context=ros_context, parameter_overrides=[
        Parameter('data_root', value=str(data)), Parameter('base_checkpoint', value=str(base)),
        Parameter('online.rescan_s', value=1.0)])
    inference = InferenceNode(context=ros_context, parameter_overrides=[
        Parameter('device', value='cpu'), Parameter('checkpoint', value=str(base)),
        Parameter('discovery_period_s', value=0.1)])
    for node in (writer, trainer, inference):
        executor.add_node(node)
    phones: Phones | None = None
    try:
        with running_bridge(ros_context, executor, port):
            wait_until(lambda: inference.server.version == 'dash-v1', 30.0, 'model loaded')
            phones = Phones(port)
            wait_until(phones.takes_done.is_set, 30.0, 'the two takes')
            with open_page(browser, f'http://127.0.0.1:{port}/dashboard#token={TOKEN}') as page:
                wait_until(lambda: _dashboard_status(page).get('authorized'), 10.0,
                           'the dashboard to be let in')

                def shown() -> bool:
                    snap = page.evaluate('window.robopocketDashboard.last()') or {}
                    rows = {(r['user'], r['kind']): r
                            for r in snap.get('episodes', {}).get('by_user', [])}
                    return (rows.get(('ana', 'demo'), {}).get('saved') == 1
                            and rows.get(('ben', 'correction'), {}).get('discarded') == 1
                            and ((snap.get('models') or {}).get('trainer') or {}).get(
                                'state') in ('waiting_for_corrections', 'training')
                            and (snap.get('inference') or {}).get('queries', 0) > 0
                            and snap.get('dataset') is not None)
                wait_until(shown, 40.0, 'the takes, the trainer and foresight on the page')
                page.wait_for_timeout(1200)           # one more render of everything
                devices = page.locator('#devices-table tr[data-device]')
                rows = {devices.nth(i).get_attribute('data-device'): devices.nth(i).inner_text()
                        for i in range(devices.count())}
                ana = page.locator('#episodes-table tr[data-user="ana"][data-kind="demo"]')
                ben = page.locator('#episodes-table tr[data-user="ben"]'
                                   '[data-kind="correction"]')
                ana_text, ben_text = ana.inner_text(), ben.inner_text()
                model = page.locator('#model-current').inner_text()
                trainer_text = page.locator('#trainer-state').inner_text()
                latency = page.locator('#latency-summary').inner_text()
                dataset = page.locator('#dataset').inner_text()
                hist_drawn = _non_blank(page, 'latency-hist')
                shot = page.screenshot(full_page=True)
                (tmp_path / 'dashboard.png').write_bytes(shot)
                page.set_viewport_size({'width': 400, 'height': 1280})   # a phone
                page.wait_for_timeout(1200)
                narrow_width, cut = page.evaluate(CUT_OFF)
                (tmp_path / 'dashboard-400.png').write_bytes(page.screenshot(full_page=True))
    finally:
        if phones is not None:
            phones.join()
        for node in (inference, trainer, writer):
            executor.remove_node(node)
            node.destroy_node()
    assert set(rows) == {'pocket_left', 'pocket_right'}
    assert 'ana' in rows['pocket_left'] and 'ben' in rows['pocket_right']
    assert 'dash-v1' in rows['pocket_left']              # the model its foresight came from
    assert '1' in ana_text.split() and '1' in ben_text.split()
    assert 'dash-v1' in model
    assert 'waiting_for_corrections' in trainer_text or 'training' in trainer_text
    assert 'ms' in latency and hist_drawn
    assert str(data) in dataset
    screenshot = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)
    assert screenshot is not None and screenshot.std() > 10
    assert narrow_width <= 400 and cut == [], cut          # readable on a 400 px screen


def test_a_wrong_token_shows_nothing(browser: Browser, ros_context: Context,
                                     executor: SingleThreadedExecutor) -> None:
    port = free_port()
    with running_bridge(ros_context, executor, port), \
            open_page(browser, f'http://127.0.0.1:{port}/dashboard#token=wrong') as page:
        wait_until(lambda: _dashboard_status(page).get('error'), 10.0, 'the refusal')
        page.wait_for_timeout(2500)                  # past the first reconnect backoff
        status = _dashboard_status(page)
        error = page.locator('#dash-error').inner_text()
        devices = page.locator('#devices-table tr[data-device]').count()
        last = page.evaluate('window.robopocketDashboard.last()')
    assert not status['authorized'] and status['snapshots'] == 0 and status['reconnects'] == 0
    assert '4001' in error and devices == 0 and last is None


def test_without_a_token_the_dashboard_asks_for_one(
        browser: Browser, ros_context: Context, executor: SingleThreadedExecutor) -> None:
    port = free_port()
    with running_bridge(ros_context, executor, port), \
            open_page(browser, f'http://127.0.0.1:{port}/dashboard') as page:
        page.wait_for_selector('#login', state='visible', timeout=10_000)
        assert page.evaluate('window.robopocketDashboard.last()') is None
        page.fill('#token', TOKEN)
        page.locator('#login [type=submit]').click()
        wait_until(lambda: _dashboard_status(page).get('snapshots', 0) >= 1, 10.0,
                   'snapshots after logging in')
        assert page.url.endswith(f'#token={TOKEN}')
