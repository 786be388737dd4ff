"""Headless Debian chromium driven by playwright, for the dashboard tests.

playwright's own browser download does not work on this machine, so the tests use Debian's chromium
(``/usr/bin/chromium``). When it is missing, :func:`chromium_executable` installs it with
``apt-get install -y chromium`` (CI runs as root) and says so on stderr; when that is impossible the
test fails with the reason — it is never skipped.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

CHROMIUM = Path('/usr/bin/chromium')
FLAGS = ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
         '--disable-background-networking', '--disable-component-update', '--disable-sync']


def _say(text: str) -> None:
    print(f'[browser] {text}', file=sys.__stderr__, flush=True)


def _apt_install() -> str:
    """Install Debian's chromium; return '' or the reason it failed."""
    if shutil.which('apt-get') is None:
        return 'apt-get is not available'
    if os.geteuid() != 0:
        return 'installing it needs root (run: sudo apt-get install -y chromium)'
    env = dict(os.environ, DEBIAN_FRONTEND='noninteractive')
    for cmd in (['apt-get', 'install', '-y', 'chromium'], ['apt-get', 'update'],
                ['apt-get', 'install', '-y', 'chromium']):
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
        if r.returncode == 0 and cmd[1] == 'install':
            return ''
        last = (r.stderr or r.stdout).strip().splitlines()[-3:]
    return 'apt-get install -y chromium failed: ' + ' | '.join(last)


def chromium_executable() -> str:
    """Path of Debian's chromium, installing it first when it is missing (fails the test otherwise)."""
    if not CHROMIUM.exists():
        _say(f'{CHROMIUM} is missing: installing Debian chromium (apt-get install -y chromium) '
             'for the dashboard test')
        reason = _apt_install()
        if reason or not CHROMIUM.exists():
            pytest.fail(f'the dashboard test needs Debian chromium at {CHROMIUM}: '
                        f'{reason or "not installed"}')
        _say(f'installed {CHROMIUM}')
    return str(CHROMIUM)


@contextlib.contextmanager
def chromium_page() -> Iterator:
    """A playwright page in a fresh headless chromium (own profile folder), closed on exit."""
    from playwright.sync_api import sync_playwright

    exe = chromium_executable()
    with tempfile.TemporaryDirectory(prefix='ehss-chromium-') as profile, sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(profile, executable_path=exe, headless=True,
                                                   args=FLAGS, viewport={'width': 1280, 'height': 860})
        try:
            page = ctx.new_page()
            errors: list[str] = []
            page.on('pageerror', lambda e: errors.append(str(e)))
            yield page
            assert not errors, f'the page raised: {errors}'
        finally:
            ctx.close()
