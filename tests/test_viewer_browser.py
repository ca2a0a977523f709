"""The viewer in headless Chromium: the page loads, the hand and the robot are drawn (pixels checked)."""

import os
import sys
import tempfile
import threading
import time

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))

from test_viewer import REFERENCE, scene  # noqa: E402,F401  (the module fixture)

CHROMIUM = "/usr/bin/chromium"
# As root, without a GPU: WebGL through SwiftShader; no network, no background services.
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-quic",
    "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip

pytestmark = pytest.mark.slow


def _hue_share(rgb: np.ndarray, colour: tuple[int, int, int]) -> float:
    """Share of pixels with ``colour``'s channel order and a clear saturation (shading keeps both; grey has neither)."""
    px = rgb.reshape(-1, 3).astype(int)
    order = np.argsort(colour)
    lo, mid, hi = px[:, order[0]], px[:, order[1]], px[:, order[2]]
    return float(((hi - lo > 40) & (mid >= lo) & (hi >= mid)).mean())


def test_page_loads_and_the_hand_and_robot_are_drawn(scene, tmp_path):  # noqa: F811
    playwright = pytest.importorskip("playwright.sync_api")
    if not os.access(CHROMIUM, os.X_OK):
        pytest.skip(f"{CHROMIUM} missing (make test-slow installs the Debian chromium package)")
    from PIL import Image

    from fsglove_sdk.calibration.calibrate import calibrate
    from fsglove_sdk.calibration.session import CalibrationSession
    from fsglove_sdk.cli.view_cmd import robot_factory
    from fsglove_sdk.hand import load_hand_model
    from fsglove_sdk.sources import open_source
    from fsglove_sdk.viewer.app import ViewerApp
    from fsglove_sdk.viewer.scene import HAND_COLOR, ROBOT_COLOR
    from fsglove_sdk.viewer.state import ViewerMode, ViewerState

    session = CalibrationSession(REFERENCE)
    for frame in scene.frames:
        session.feed(frame)
    profile = calibrate(session.capture, scene.model, solve_shape=False).profile

    state = ViewerState(load_hand_model, profile)
    app = ViewerApp(open_source("sim:right,duration=60"), state, robot_factory("auto"), port=0, fps=30.0)
    app.start()
    runner = threading.Thread(target=app.run, args=(60.0,), daemon=True)
    runner.start()
    shot = tmp_path / "viewer.png"
    try:
        with playwright.sync_playwright() as p, tempfile.TemporaryDirectory() as profile_dir:
            browser = p.chromium.launch_persistent_context(
                profile_dir, executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS, viewport={"width": 1200, "height": 800}
            )
            page = browser.new_page()
            page.goto(app.url, timeout=30_000)
            page.wait_for_selector("canvas", timeout=30_000)
            page.get_by_text("Streaming with the profile").wait_for(timeout=30_000)
            deadline = time.monotonic() + 30
            while app.frames_drawn < 30 and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(2.0)  # let the client render what arrived
            page.screenshot(path=str(shot))
            browser.close()
    finally:
        app.stop()
        runner.join(5.0)
    assert state.snapshot().mode is ViewerMode.STREAMING
    assert app.frames_drawn >= 30 and app.render_errors == 0, app.last_error
    rgb = np.asarray(Image.open(shot).convert("RGB"))
    scene3d = rgb[:, : rgb.shape[1] - 340]  # left of viser's control panel (about 320 px wide, at the right)
    background = np.median(scene3d.reshape(-1, 3), axis=0)
    differs = float((np.abs(scene3d.astype(int) - background).max(axis=2) > 30).mean())
    hand = _hue_share(scene3d, HAND_COLOR)
    robot = _hue_share(scene3d, ROBOT_COLOR)
    # The hand covers a few percent of the view, the (larger) robot more; the grey grid matches neither colour.
    assert differs > 0.02, f"only {differs:.2%} of the 3D view differs from the background"
    assert hand > 0.005, f"hand colour covers {hand:.2%} of the 3D view (screenshot {shot})"
    assert robot > 0.01, f"robot colour covers {robot:.2%} of the 3D view (screenshot {shot})"
