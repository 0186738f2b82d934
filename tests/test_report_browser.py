"""The 3D views in a real browser: headless Chromium opens the job's report.html and an
``evaluate --report`` page from disk, over the DevTools protocol (on pipes, no network), and the
test checks that the canvas drew the shell (non-background pixels, in the colours of the layers)
and that the page logged no console message, threw nothing and caused no error in the browser's log.

Screenshots are kept: under pytest's tmp path and copied to ``tests/artifacts/`` (gitignored).
Skips only when no ``chromium`` is installed, and never under CI (the ``chromium`` fixture;
``.ci/run`` installs it).
"""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import trimesh

from freeshell_fab.fidelity.evaluate import Scan, evaluate_scan
from freeshell_fab.job.report import render_report, render_scan_report

ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
# without the networking switches the browser tries to reach update and sync servers, which this
# closed network refuses; swiftshader gives WebGL without a GPU
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--remote-debugging-pipe"]
BACKGROUND = np.array([240, 243, 247])  # the canvas' clear colour (0.94, 0.95, 0.97) and CSS background


class Browser:
    """Chromium with the DevTools protocol on file descriptors 3 (commands) and 4 (replies):
    NUL-terminated JSON messages."""

    def __init__(self, executable: str, profile: Path):
        to_child, self._commands = os.pipe()
        self._replies, from_child = os.pipe()

        def wire() -> None:  # in the child: the protocol's pipes on fds 3 and 4 (dup2 makes them inheritable)
            os.dup2(to_child, 3)
            os.dup2(from_child, 4)

        self.process = subprocess.Popen([executable, *FLAGS, f"--user-data-dir={profile}", "about:blank"],
                                        preexec_fn=wire, close_fds=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_child)
        os.close(from_child)
        self._buffer = b""
        self._next = 0
        self.events: list[dict] = []

    def _read(self, deadline: float) -> dict:
        import select

        while b"\0" not in self._buffer:
            ready, _, _ = select.select([self._replies], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                raise TimeoutError("chromium did not answer")
            chunk = os.read(self._replies, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the DevTools pipe")
            self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def send(self, method: str, params: dict | None = None, session: str | None = None, timeout: float = 60.0) -> dict:
        self._next += 1
        message = {"id": self._next, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self._commands, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            reply = self._read(deadline)
            if reply.get("id") == self._next:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]
            self.events.append(reply)

    def wait_for(self, method: str, timeout: float = 60.0) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            for event in self.events:
                if event.get("method") == method:
                    return event
            self.events.append(self._read(deadline))

    def close(self) -> None:
        try:
            self.send("Browser.close", timeout=10)
        except Exception:
            pass
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
        os.close(self._commands)
        os.close(self._replies)


def open_page(chromium: str, path: Path, tmp_path: Path, canvas_id: str) -> tuple[np.ndarray, list[dict], str]:
    """Load ``path`` in a fresh headless Chromium (the executable ``chromium``); return the
    screenshot (h, w, 3), the console messages, exceptions and error log entries, and whether the
    canvas reported a drawing."""
    from PIL import Image

    browser = Browser(chromium, tmp_path / "chromium-profile")
    try:
        target = browser.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = browser.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log"):
            browser.send(f"{domain}.enable", session=session)
        browser.send("Emulation.setDeviceMetricsOverride", {"width": 1100, "height": 1500, "deviceScaleFactor": 1, "mobile": False},
                     session=session)
        browser.send("Page.navigate", {"url": path.as_uri()}, session=session)
        browser.wait_for("Page.loadEventFired")
        drawn = browser.send("Runtime.evaluate", {
            "expression": "new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => "
                          f"r(document.getElementById({json.dumps(canvas_id)}).getAttribute('data-drawn')))))",
            "awaitPromise": True, "returnByValue": True}, session=session)["result"].get("value")
        browser.send("Runtime.evaluate", {"expression": f"document.getElementById({json.dumps(canvas_id)}).scrollIntoView()"},
                     session=session)
        shot = browser.send("Page.captureScreenshot", {"format": "png"}, session=session)["data"]
        # the pages log nothing, so any console call counts; of the browser's own log only errors
        # (swiftshader reports "GPU stall due to ReadPixels" as a warning when the screenshot reads the canvas)
        problems = [e for e in browser.events if e.get("method") in ("Runtime.consoleAPICalled", "Runtime.exceptionThrown")
                    or (e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error")]
    finally:
        browser.close()
    png = base64.b64decode(shot)
    picture = tmp_path / f"{path.stem}.png"
    picture.write_bytes(png)
    ARTIFACTS.mkdir(exist_ok=True)
    shutil.copy(picture, ARTIFACTS / picture.name)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")), problems, drawn


def canvas_pixels(image: np.ndarray) -> np.ndarray:
    """The pixels (k, 3) of the screenshot that are neither page nor canvas background."""
    flat = image.reshape(-1, 3).astype(int)
    background = np.abs(flat - BACKGROUND).max(axis=1) <= 3
    page = np.abs(flat - [245, 247, 250]).max(axis=1) <= 3
    white = flat.min(axis=1) >= 250
    return flat[~background & ~page & ~white]


def test_the_job_report_draws_the_predicted_shell(chromium, tmp_path):
    from freeshell_fab.examples import make_example
    from freeshell_fab.fidelity.tolerances import predict_tolerances
    from freeshell_fab.flatten import flatten
    from freeshell_fab.job.model import JobReport, ProfileSummary
    from freeshell_fab.mesh import remesh
    from freeshell_fab.profiles import resolve_profile

    profile = resolve_profile("x1-polyterra")  # a weak material: the shell stands off its target, in colour
    V, F = remesh(*make_example("hemisphere"), faces=60)
    layout = flatten(V, F, shrink_rate=0.14, cutting_rate=0.1)
    prediction = predict_tolerances(layout, profile, samples=2)
    report = JobReport(
        started_utc="2026-01-01T00:00:00+00:00", mesh="hemisphere.obj", out_dir=str(tmp_path), mesh_options={}, dry_run=True,
        profile=ProfileSummary(name="x1-polyterra", printer="x1", printer_flavor="bambu", can_stream=False, material="polyterra",
                               material_vendor="Polymaker", bath_temperature_c=75, material_shrink_rate=0.04, usable_shrink_rate=0.04),
        prediction=prediction.metrics,
    )
    page = tmp_path / "report.html"
    page.write_text(render_report(report, "", layout, prediction), encoding="utf-8")
    image, problems, drawn = open_page(chromium, page, tmp_path, "shell-view")
    assert problems == [], problems
    assert drawn == "1"
    shell = canvas_pixels(image)
    assert len(shell) > 20_000, f"only {len(shell)} drawn pixels"
    # the deviation colours (saturated, not the grey target) cover part of the shell
    saturated = (shell.max(axis=1) - shell.min(axis=1)) > 80
    assert saturated.sum() > 5_000


def test_the_scan_report_draws_the_error_map(chromium, tmp_path):
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=40.0)
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    points = np.asarray(trimesh.sample.sample_surface(mesh, 6000, seed=2)[0])
    points *= 1.0 + np.random.default_rng(3).uniform(0.0, 0.1, size=(len(points), 1))  # 0-4 mm off: blue to orange
    evaluation = evaluate_scan(Scan(points=points), V, F, align=False)
    page = tmp_path / "scan-report.html"
    page.write_text(render_scan_report(evaluation, V, F, "points against a sphere", 5.0), encoding="utf-8")
    image, problems, drawn = open_page(chromium, page, tmp_path, "scan-view")
    assert problems == [], problems
    assert drawn == "1"
    drawn_pixels = canvas_pixels(image)
    assert len(drawn_pixels) > 20_000
    blue = (drawn_pixels[:, 2] > 150) & (drawn_pixels[:, 0] < 100)
    warm = (drawn_pixels[:, 0] > 150) & (drawn_pixels[:, 2] < 100)
    assert blue.sum() > 500 and warm.sum() > 500  # both ends of the error ramp are on screen
