"""Headless Chromium for the replay-page tests: one browser per test process, driven over the
DevTools protocol on a pipe (``--remote-debugging-pipe``), one fresh tab per screenshot.

A ``chromium --headless --screenshot`` launch per picture cost ~3 s (the browser's start), and
the suite takes ~20 pictures; here the browser starts once per xdist worker and a picture costs
its page's load and render (~1.3 s). A picture is taken as ``--screenshot --window-size=800,600
--virtual-time-budget=B`` takes one: a new 800 x 600 tab whose virtual time is paused, the page
navigated, then ``B`` ms of virtual time (``Emulation.setVirtualTimePolicy``, the flag's own
mechanism; here counted from the navigation's commit) before the capture. A still frame
(``?t=...``) is the flag's picture pixel for pixel; a playing page is a little further on.
The browser runs with the flags the environment notes give (``--no-sandbox --disable-gpu
--use-angle=swiftshader --enable-unsafe-swiftshader``, a fresh profile folder).
"""

from __future__ import annotations

import atexit
import base64
import json
import os
import select
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# In CI (CI=true, where .ci/run installs chromium) a missing browser fails instead of skipping.
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None and not os.environ.get("CI"),
    reason="chromium is not on PATH (apt-get install -y chromium)")
WIDTH, HEIGHT = 800, 600
# both ways of taking a picture (a DevTools tab, a --screenshot launch) start Chromium so
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--disable-background-networking",
         "--disable-component-update", "--no-first-run", f"--window-size={WIDTH},{HEIGHT}")
REPLY_TIMEOUT_S = 60.0  # a page that never renders fails the test, it does not hang it


class BrowserError(RuntimeError):
    """The browser died, or a DevTools call failed or took longer than ``REPLY_TIMEOUT_S``."""


class Browser:
    """One headless Chromium process and its DevTools pipe (fds 3 and 4 of the child)."""

    def __init__(self) -> None:
        if CHROMIUM is None:
            raise BrowserError("chromium is not on PATH (apt-get install -y chromium)")
        self._profile = tempfile.mkdtemp(prefix="mgddf-chromium-")
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()

        def as_fds_3_and_4() -> None:  # the pipe ends where --remote-debugging-pipe reads
            r, w = os.dup(to_child_r), os.dup(from_child_w)  # (either may be 3 or 4 itself)
            os.dup2(r, 3)
            os.dup2(w, 4)

        self._proc = subprocess.Popen(
            [CHROMIUM, *FLAGS, "--remote-debugging-pipe", f"--user-data-dir={self._profile}",
             "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            preexec_fn=as_fds_3_and_4, pass_fds=(3, 4))  # (kept open after preexec_fn)
        os.close(to_child_r)
        os.close(from_child_w)
        self._next_id = 0
        self._buffer = b""

    # ------------------------------------------------------------------ the protocol
    def _send(self, method: str, params: dict | None = None, session: str | None = None) -> int:
        self._next_id += 1
        msg: dict = {"id": self._next_id, "method": method, "params": params or {}}
        if session is not None:
            msg["sessionId"] = session
        os.write(self._to_child, json.dumps(msg).encode() + b"\0")
        return self._next_id

    def _read(self) -> dict:
        while b"\0" not in self._buffer:
            ready, _, _ = select.select([self._from_child], [], [], REPLY_TIMEOUT_S)
            if not ready:
                raise BrowserError(f"chromium did not answer in {REPLY_TIMEOUT_S:.0f} s")
            chunk = os.read(self._from_child, 1 << 20)
            if not chunk:
                raise BrowserError(f"chromium closed its DevTools pipe (exit code "
                                   f"{self._proc.poll()})")
            self._buffer += chunk
        raw, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(raw)

    def call(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        """Send one command and return its result (events read meanwhile are dropped)."""
        want = self._send(method, params, session)
        while True:
            msg = self._read()
            if msg.get("id") == want:
                if "error" in msg:
                    raise BrowserError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def _wait_event(self, method: str, session: str) -> None:
        while True:
            msg = self._read()
            if msg.get("method") == method and msg.get("sessionId") == session:
                return

    # ------------------------------------------------------------------ a picture
    def screenshot(self, url: str, budget_ms: int) -> bytes:
        """PNG bytes of ``url`` in a fresh 800 x 600 tab after ``budget_ms`` of virtual time."""
        try:
            target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
            session = self.call("Target.attachToTarget",
                                {"targetId": target, "flatten": True})["sessionId"]
            self.call("Emulation.setDeviceMetricsOverride",
                      {"width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1,
                       "mobile": False}, session)
            self.call("Emulation.setVirtualTimePolicy", {"policy": "pause"}, session)
            self.call("Page.navigate", {"url": url}, session)
            self._send("Emulation.setVirtualTimePolicy",
                       {"policy": "pauseIfNetworkFetchesPending", "budget": budget_ms}, session)
            self._wait_event("Emulation.virtualTimeBudgetExpired", session)
            self.call("Page.bringToFront", None, session)  # (a background tab draws no frame)
            data = self.call("Page.captureScreenshot", {"format": "png"}, session)["data"]
        except BaseException:
            self.close()  # a browser in an unknown state: the next picture starts a new one
            raise
        self.call("Target.closeTarget", {"targetId": target})
        return base64.b64decode(data)

    @property
    def alive(self) -> bool:
        return self._proc.poll() is None and self._to_child >= 0

    def close(self) -> None:
        """Kill the browser, close the pipe, remove the profile (once; again does nothing)."""
        if self._to_child < 0:
            return
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.wait()
        for fd in (self._to_child, self._from_child):
            os.close(fd)
        self._to_child = self._from_child = -1
        shutil.rmtree(self._profile, ignore_errors=True)


_BROWSER: Browser | None = None


def screenshot(page: Path, out: Path, query: str, budget_ms: int = 5000) -> np.ndarray:
    """RGB pixels (600, 800, 3) as int16 of ``page?query`` rendered by headless Chromium after
    ``budget_ms`` of virtual time; the PNG is written to ``out`` (to look at)."""
    from PIL import Image

    global _BROWSER
    if _BROWSER is None or not _BROWSER.alive:
        if _BROWSER is not None:
            _BROWSER.close()
        _BROWSER = Browser()
        atexit.register(_BROWSER.close)
    url = f"{page.resolve().as_uri()}?{query}"
    try:
        out.write_bytes(_BROWSER.screenshot(url, budget_ms))
    except BrowserError as exc:  # (closed by screenshot: the next picture starts a new one)
        # once seen beside two busy processes: a capture that did not answer in 60 s. The
        # picture is taken again the flag's way, a browser of its own, and the test says so
        warnings.warn(f"the DevTools picture of {page.name}?{query} failed ({exc}); taken "
                      f"again by a chromium --screenshot launch", stacklevel=2)
        _launch_screenshot(url, out, budget_ms)
    return np.asarray(Image.open(out).convert("RGB"), dtype=np.int16)


def _launch_screenshot(url: str, out: Path, budget_ms: int) -> None:
    """``url`` as a PNG at ``out`` by one ``chromium --headless --screenshot`` launch."""
    profile = tempfile.mkdtemp(prefix="mgddf-chromium-")
    try:
        subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", f"--screenshot={out}",
                        f"--virtual-time-budget={budget_ms}", url],
                       check=True, capture_output=True, timeout=120)
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def changed(a: np.ndarray, b: np.ndarray, tol: int = 30) -> int:
    """Number of pixels whose colour differs by more than ``tol`` in some channel."""
    return int(np.count_nonzero(np.abs(a - b).max(axis=2) > tol))
