"""Test rig for the web phone: Debian's chromium driven by Playwright, the page on a bridge.

Without chromium the browser tests skip with one line that names the install command (CI
installs it, so CI always runs them).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from playwright.sync_api import Browser, Page, Playwright, sync_playwright

from robopocket_ros.web import phone_url

CHROMIUM = shutil.which('chromium') or shutil.which('chromium-browser')
FLAGS = ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
         '--disable-background-networking', '--disable-component-update', '--disable-sync',
         '--use-fake-device-for-media-stream', '--use-fake-ui-for-media-stream']
"""Headless chromium as root, offline (no background connections), with a fake camera
that needs no permission prompt."""

needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason='browser tests need chromium: apt-get install chromium')


@contextmanager
def playwright_session() -> Iterator[Playwright]:
    """Playwright's driver (one per thread at a time)."""
    with sync_playwright() as playwright:
        yield playwright


@contextmanager
def chromium(playwright: Playwright, *flags: str) -> Iterator[Browser]:
    """A headless chromium with :data:`FLAGS` and ``flags``."""
    assert CHROMIUM is not None
    browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True,
                                         args=[*FLAGS, *flags])
    try:
        yield browser
    finally:
        browser.close()


def page_url(port: int, token: str, *, tls: bool = False, device: str = 'web_phone',
             **query: str) -> str:
    """The web phone on the bridge at 127.0.0.1:port with a synthetic camera path."""
    url = phone_url('127.0.0.1', port, token, tls=tls, device=device, synthetic=True)
    extra = ''.join(f'&{key}={value}' for key, value in query.items())
    return url.replace('#', extra + '#', 1)


@contextmanager
def open_page(browser: Browser, url: str) -> Iterator[Page]:
    """A fresh browser context (no storage from other tests) showing ``url``; the page's
    console errors fail the test."""
    context = browser.new_context(viewport={'width': 720, 'height': 1280})
    page = context.new_page()
    errors: list[str] = []
    page.on('pageerror', lambda exc: errors.append(str(exc)))
    page.goto(url)
    try:
        yield page
    finally:
        context.close()
    assert not errors, f'the page threw: {errors}'


def status(page: Page) -> dict[str, Any]:
    """``window.robopocket.status()``."""
    result: dict[str, Any] = page.evaluate('window.robopocket.status()')
    return result


def wait_status(page: Page, predicate: Callable[[dict[str, Any]], bool], what: str,
                timeout: float = 20.0) -> dict[str, Any]:
    """Poll the page's status until ``predicate`` holds; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        current = page.evaluate('window.robopocket ? window.robopocket.status() : null')
        if current is not None and predicate(current):
            return dict(current)
        if time.monotonic() > deadline:
            pytest.fail(f'timed out after {timeout:.0f} s waiting for {what}; '
                        f'status: {current}')
        page.wait_for_timeout(50)
