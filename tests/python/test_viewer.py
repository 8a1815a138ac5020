"""The viewer page in headless Chromium (Debian's `chromium`), driven over the
DevTools protocol: it loads without console errors and draws a skeleton while
a session replays. The screenshot is kept under target/."""
import json
import os
import pathlib
import re
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.request

import numpy as np
import pytest
from PIL import Image
from websockets.sync.client import connect

from conftest import ROOT, TARGET, binary, run

# viewer.js: the bones' colours (tracked, and lost: the fit collapsed).
BONE_RGB = [(0xFF, 0x9D, 0x2E), (0xF8, 0x51, 0x49)]


def chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    pytest.fail("no chromium: install Debian's `chromium` package (CI does)")


class Cdp:
    """A minimal DevTools-protocol client for one page."""

    def __init__(self, ws_url):
        self.ws = connect(ws_url, max_size=64 * 1024 * 1024, open_timeout=20)
        self.next_id = 0
        self.events = []

    def call(self, method, **params):
        self.next_id += 1
        my_id = self.next_id
        self.ws.send(json.dumps({"id": my_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=30))
            if msg.get("id") == my_id:
                if "error" in msg:
                    raise AssertionError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def evaluate(self, expr):
        r = self.call("Runtime.evaluate", expression=expr, returnByValue=True)
        return r["result"].get("value")

    def wait_for(self, expr, timeout=30):
        t0 = time.time()
        while time.time() - t0 < timeout:
            if self.evaluate(expr):
                return
            time.sleep(0.1)
        raise AssertionError(f"timed out waiting for {expr}")

    def screenshot(self, path):
        import base64
        data = self.call("Page.captureScreenshot", format="png")["data"]
        pathlib.Path(path).write_bytes(base64.b64decode(data))

    def errors(self):
        out = []
        for e in self.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.exceptionThrown":
                out.append(p["exceptionDetails"].get("text", "") + " " + str(p["exceptionDetails"].get("exception", {}).get("description", "")))
            elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append(" ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", [])))
            elif m == "Log.entryAdded" and p["entry"].get("level") == "error":
                out.append(p["entry"].get("text", ""))
        return out


def skeleton_pixels(png):
    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    near = [np.abs(img - np.array(rgb)).max(axis=2) < 24 for rgb in BONE_RGB]
    return int(np.logical_or(*near).sum())


@pytest.fixture(scope="module")
def walk_session(tmp_path_factory):
    out = tmp_path_factory.mktemp("sessions") / "walk"
    run(binary("simcams"), "render", "--rig", ROOT / "config/rigs/lab8.toml", "--motion", "builtin:walk",
        "--frames", "150", "--background-frames", "10", "--out", out)
    return out


def test_viewer_draws_the_skeleton_without_console_errors(walk_session, tmp_path):
    # 10 mm voxels: the replay keeps up in real time while Chromium shares the two cores.
    config = tmp_path / "voxcap.toml"
    config.write_text(f'[rig]\nfile = "{ROOT / "config/rigs/lab8.toml"}"\n\n[volume]\n'
                      'min_mm = [-1000.0, -1000.0, 0.0]\nmax_mm = [1000.0, 1000.0, 2200.0]\nvoxel_mm = 10.0\n')
    server = subprocess.Popen([binary("voxcap"), "replay", str(walk_session), "--config", str(config),
                               "--serve", "127.0.0.1:0", "--wait-clients", "2", "--linger-s", "20"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    profile = tempfile.mkdtemp(prefix="voxcap-chromium-")
    browser = None
    try:
        line = server.stderr.readline()
        m = re.search(r"http://(127\.0\.0\.1:\d+)/", line)
        assert m, f"voxcap did not say where it serves: {line!r}"
        addr = m.group(1)
        browser = subprocess.Popen([chromium(), "--headless", "--no-sandbox", "--disable-gpu",
                                    "--no-first-run", "--disable-extensions", f"--user-data-dir={profile}",
                                    "--remote-debugging-port=0", "--window-size=1000,700", "about:blank"],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        devtools = None
        t0 = time.time()
        while devtools is None and time.time() - t0 < 60:
            l = browser.stderr.readline()
            mm = re.search(r"DevTools listening on ws://([^/]+)/", l)
            if mm:
                devtools = mm.group(1)
        assert devtools, "chromium did not open its DevTools port"
        pages = json.load(urllib.request.urlopen(f"http://{devtools}/json/list"))
        page = next(p for p in pages if p["type"] == "page")
        cdp = Cdp(page["webSocketDebuggerUrl"])
        for domain in ("Runtime", "Log", "Page"):
            cdp.call(f"{domain}.enable")
        cdp.call("Page.navigate", url=f"http://{addr}/")
        # The viewer is client 1: it has the hello (rig, frusta) but no pose yet.
        cdp.wait_for("window.voxcapViewer && window.voxcapViewer.hello !== null")
        time.sleep(0.5)
        empty = tmp_path / "empty.png"
        cdp.screenshot(empty)
        assert cdp.evaluate("window.voxcapViewer.poses") == 0
        # Client 2 starts the replay; it reads every pose meanwhile.
        received = []

        def reader():
            try:
                with connect(f"ws://{addr}/ws") as ws:
                    for msg in ws:
                        received.append(json.loads(msg)["type"])
            except Exception:  # the server is killed at the end of the test
                pass
        t = threading.Thread(target=reader, daemon=True)
        t.start()
        cdp.wait_for("window.voxcapViewer.poses > 30", timeout=60)
        shot = TARGET.parent / "viewer-screenshot.png"
        cdp.screenshot(shot)
        print(f"viewer screenshot: {shot}")
        assert cdp.errors() == [], cdp.errors()
        empty_px, skel_px = skeleton_pixels(empty), skeleton_pixels(shot)
        assert empty_px == 0 and skel_px > 300, (empty_px, skel_px)
        assert cdp.evaluate("window.voxcapViewer.voxelMessages") > 0
        assert received[0] == "hello" and "pose" in received
    finally:
        if browser:
            browser.kill()
        server.kill()
        shutil.rmtree(profile, ignore_errors=True)
