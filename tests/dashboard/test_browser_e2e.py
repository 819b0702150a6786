"""End to end in a real browser: headless Chromium (Debian's package, driven by Playwright; no
browser download) opens the dashboard of a simulated rig run by `cellbot up`, sees live frames
and a moving trail, picks a decoy (a second dark object drawn into the frames) by a click on the
image and the vision node tracks it, picks the cellbot back, applies a detector setting to the
vision node (and sees a bad one refused), plays a path (reference points reach the bus), starts a
circular-training job in the controller node and aborts it, clicks STOP, and the firmware (the
Python emulator, observed directly in this process) has every coil off within STOP_DEADLINE_S. The page then shows the firmware's
confirmation; Release lets the field on again. A screenshot of the page during the run is
written to docs/img/dashboard.png (linked from docs/dashboard.md).
"""

from __future__ import annotations

import math
import shutil
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from cellbot.bus.messages import Frame, ReferencePoint
from cellbot.dashboard.live_state import StageToPixel
from cellbot.rig import load_rig
from cellbot.vision.calibration import PixelToStage
from cellbot.vision.synthetic import disc_coverage

from ..integration.conftest import STARTUP_TIMEOUT_S, Stack, free_port, make_stack  # noqa: F401  (fixture)

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
# Playwright adds --headless (headless=True) and takes the fresh profile as user_data_dir.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
# The stated deadline from the click to every coil off (docs/dashboard.md). The path is browser ->
# WebSocket -> dashboard node -> bus -> supervisor -> bus -> link -> serial -> firmware; it takes
# tens of ms (the measured figure is printed); the rest is slack for a loaded 2-core machine.
STOP_DEADLINE_S = 1.0
SCREENSHOT = Path(__file__).resolve().parents[2] / "docs" / "img" / "dashboard.png"
NODES = ["link", "vision", "estimator", "controller"]


def rolling_script(tmp_path) -> str:
    path = tmp_path / "script.toml"
    path.write_text(
        'format = "cellbot-command-script"\nversion = 1\n'
        "[[step]]\nduration_s = 120.0\nfrequency_hz = 3.0\nheading_rad = 0.6\n"
    )
    return str(path)


class Decoy:
    """Stands in for the stack's frame publisher: once placed (`xy`), every frame gets a second dark
    object, fainter than the cellbot (so acquisition alone would never choose it)."""

    def __init__(self, publisher):
        self.publisher, self.xy = publisher, None

    def put(self, frame: Frame) -> None:
        if self.xy is not None:
            dimmed = frame.pixels * (1.0 - 0.45 * disc_coverage(frame.pixels.shape, *self.xy, 5.0))
            frame = Frame(
                frame.t_ns, 0, np.clip(np.round(dimmed), 0, 255).astype(np.uint8), frame.roi_x, frame.roi_y
            )
        self.publisher.put(frame)


def click_image_at(page, x_px: float, y_px: float) -> None:
    """A real mouse click on the live image where sensor pixel (x_px, y_px) is drawn (scrolled into view)."""
    x, y = (
        page.evaluate(f"""(() => {{ const c = document.getElementById('image'), box = c.getBoundingClientRect(),
        im = window.cellbot.state.image;
        return [({x_px} - im.roi_x) * im.scale * box.width / c.width,
                ({y_px} - im.roi_y) * im.scale * box.height / c.height]; }})()""")
    )
    page.locator("#image").click(position={"x": x, "y": y})


def detection_near(x_px: float, y_px: float, within_px: float = 3.0) -> str:
    return (
        f"(() => {{ const d = window.cellbot.state.detection; return d && d.found && "
        f"Math.hypot(d.x_px - {x_px}, d.y_px - {y_px}) < {within_px}; }})()"
    )


def coils_off(driver) -> bool:
    return driver.state.name != "ACTIVE" and not np.any(driver._duty)


@pytest.fixture
def browser(tmp_path):
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed (`make apt` installs it)")
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="playwright is a dev dependency (`make venv`)"
    )
    with sync_api.sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            tmp_path / "chromium-profile",
            executable_path=CHROMIUM,
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={"width": 1400, "height": 1000},
        )
        try:
            yield context
        finally:
            context.close()


def test_page_shows_the_live_rig_and_stop_turns_every_coil_off(make_stack, browser, tmp_path):  # noqa: F811
    port = free_port()
    stack = make_stack(
        nodes=NODES,
        control={"script": rolling_script(tmp_path)},
        extra={
            "dashboard": {
                "enabled": True,
                "port": port,
                "stream_fps": 5.0,
                "directory": str(tmp_path / "dashboard"),
            }
        },
    )
    stack._frame_pub = decoy = Decoy(stack._frame_pub)  # the stack's camera now publishes through it
    url = f"http://127.0.0.1:{port}/"
    stack.wait(lambda: _answers(url + "health"), STARTUP_TIMEOUT_S, "the dashboard to serve")
    stack.wait(stack.field_on, STARTUP_TIMEOUT_S, "the field to come on")

    page = browser.new_page()
    page.goto(url)
    page.wait_for_function("window.cellbot.frames >= 3", timeout=30_000)
    page.wait_for_function(
        "window.cellbot.state && window.cellbot.state.trail_px.length >= 5", timeout=30_000
    )
    first = page.evaluate("window.cellbot.state.trail_px.at(-1)")
    page.wait_for_function(
        f"(() => {{ const p = window.cellbot.state.trail_px.at(-1);"
        f" return Math.hypot(p[0] - {first[0]}, p[1] - {first[1]}) > 10; }})()",
        timeout=30_000,
    )
    frames_before = page.evaluate("window.cellbot.frames")
    page.wait_for_function(f"window.cellbot.frames > {frames_before}", timeout=10_000)  # still live
    assert "running" in page.text_content("#supervisor")
    assert "FIELD ON" in page.text_content("#fw-badge")
    assert set(page.evaluate("Object.keys(window.cellbot.state.nodes)")) >= set(NODES + ["dashboard"])
    assert "none (set [control] model)" in page.text_content("#workflow-why")
    page.click("#workflow button[data-step=iterate]")  # no model to start from: refused, and it says why
    page.wait_for_function(
        "window.cellbot.notices.some(n => n.op === 'workflow' && !n.ok && "
        "n.text.includes('needs a learned model'))",
        timeout=10_000,
    )

    # Click-pick: a decoy beside the cellbot's track; a click on it makes vision track it.
    last = np.array(page.evaluate("window.cellbot.state.trail_px.at(-1)"))
    heading = (last - first) / np.linalg.norm(last - first)
    side = np.array([-heading[1], heading[0]])
    decoy.xy = tuple(np.clip(last + 90 * side * (1 if 40 < (last + 90 * side)[1] < 360 else -1), 30, 370))
    page.wait_for_function(
        f"(window.cellbot.state.candidates || []).some(c => Math.hypot(c.x_px - {decoy.xy[0]},"
        f" c.y_px - {decoy.xy[1]}) < 4)",
        timeout=10_000,
    )  # the page sees two objects
    click_image_at(page, *decoy.xy)
    page.wait_for_function(
        "window.cellbot.notices.some(n => n.op === 'select' && n.ok && "
        "n.text.startsWith('vision node: tracking'))",
        timeout=10_000,
    )
    page.wait_for_function(detection_near(*decoy.xy), timeout=10_000)
    assert "target: picked at" in page.text_content("#vision-applied")
    robot = page.evaluate(
        f"window.cellbot.state.candidates.reduce((a, c) => Math.hypot(c.x_px - {decoy.xy[0]}, "
        f"c.y_px - {decoy.xy[1]}) > Math.hypot(a.x_px - {decoy.xy[0]}, a.y_px - {decoy.xy[1]}) "
        f"? c : a)"
    )
    click_image_at(page, robot["x_px"], robot["y_px"])  # and back to the cellbot
    page.wait_for_function(
        f"window.cellbot.state.vision.picked_px.length && Math.hypot("
        f"window.cellbot.state.vision.picked_px[0] - {decoy.xy[0]}, "
        f"window.cellbot.state.vision.picked_px[1] - {decoy.xy[1]}) > 30",
        timeout=10_000,
    )
    page.wait_for_function(f"!({detection_near(*decoy.xy, 30)})", timeout=10_000)

    # Detector settings: a bad one is refused by the vision node (and by the preview), a good one applied.
    page.fill("#blur_px", "4")  # an even kernel: the page shows why, nothing changes
    page.click("#detector-apply")
    page.wait_for_function(
        "window.cellbot.notices.some(n => n.op === 'detector_apply' && !n.ok && "
        "n.text.includes('blur_px is an odd kernel side'))",
        timeout=10_000,
    )
    assert any(n["op"] == "detector" and not n["ok"] for n in page.evaluate("window.cellbot.notices"))
    page.fill("#blur_px", "5")
    page.fill("#min_area_px", "30")
    page.click("#detector-apply")
    page.wait_for_function(
        "window.cellbot.notices.some(n => n.op === 'detector_apply' && n.ok && "
        "n.text.includes('applied min_area_px = 30'))",
        timeout=10_000,
    )
    page.wait_for_function(
        "document.getElementById('vision-applied').textContent.includes('area 30-5000 px')", timeout=10_000
    )

    references = stack.bus.subscribe(ReferencePoint, depth=64)
    page.select_option("#shape", "circle")
    page.click("#path-start")
    stack.wait(lambda: references.get(0.1), 10, "a reference point of the played path")
    page.wait_for_function(
        "window.cellbot.state.path_px.length > 10 && window.cellbot.state.error_um.length >= 3",
        timeout=15_000,
    )
    page.click("#workflow button[data-step=circular]")
    page.wait_for_function(
        "window.cellbot.state.job && window.cellbot.state.job.state === 'running'", timeout=30_000
    )
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(SCREENSHOT), full_page=True)
    page.click("#workflow button[data-step=abort]")
    page.wait_for_function("window.cellbot.state.job.state === 'failed'", timeout=15_000)
    assert "aborted" in page.text_content("#job")

    assert not coils_off(stack.driver)
    clicked_s = time.monotonic()
    page.click("#stop")
    stack.wait(
        lambda: coils_off(stack.driver), STOP_DEADLINE_S + 10, "every coil off after STOP", poll_s=0.001
    )
    elapsed_s = time.monotonic() - clicked_s
    print(f"\nSTOP click to every coil off: {1000 * elapsed_s:.0f} ms")
    assert elapsed_s < STOP_DEADLINE_S
    assert (
        stack.driver.state.name == "IDLE" and stack.driver.watchdog_trips == 0
    )  # the link's STOP, not the watchdog
    page.wait_for_function("window.cellbot.state.stop && window.cellbot.state.stop.confirmed", timeout=10_000)
    assert "STOP confirmed by the firmware (state IDLE)" in page.text_content("#stop-status")
    assert "SAFE STOP: operator STOP" in page.text_content("#supervisor")
    time.sleep(1.0)  # the operator STOP latches: the controller keeps commanding, the field stays off
    assert coils_off(stack.driver)

    page.click("#release")
    stack.wait(stack.field_on, 20, "the field to come back on after Release")


def _answers(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=2) as response:
            return response.status == 200
    except OSError:
        return False


GOTO_TIMEOUT_S = 120.0  # a ~60 um detour at 8 um/s, the job's start-up: generous on 2 busy cores


def image_point(page, x_px: float, y_px: float) -> tuple[float, float]:
    """Where sensor pixel (x_px, y_px) is drawn, in the page's coordinates (for mouse drags)."""
    page.locator("#image").scroll_into_view_if_needed()
    box = page.locator("#image").bounding_box()
    x, y = (
        page.evaluate(f"""(() => {{ const c = document.getElementById('image'), im = window.cellbot.state.image;
        return [({x_px} - im.roi_x) * im.scale / c.width, ({y_px} - im.roi_y) * im.scale / c.height]; }})()""")
    )
    return box["x"] + x * box["width"], box["y"] + y * box["height"]


def test_a_keep_out_zone_drawn_on_the_page_and_a_goto_click_steer_the_cellbot_around_it(browser, tmp_path):  # noqa: F811
    """On the simulated rig with a model: the rig's obstacle file is drawn, the chosen path is checked
    against the model, a keep-out zone is dragged out between the cellbot and a goal, a click inside it
    is refused in one line, and a goto click beside it plans around it and takes the cellbot there."""
    from .test_iterate_live import F_MAX_HZ, physics_model

    model_path, port = tmp_path / "model.npz", free_port()
    obstacles = tmp_path / "cells.csv"
    obstacles.write_text("x_um,y_um,radius_um\n-60,50,6\n")  # in view, out of the way
    stack = Stack(
        tmp_path,
        nodes=NODES,
        control={"model": str(model_path), "f_max_hz": F_MAX_HZ},
        extra={
            "dashboard": {
                "enabled": True,
                "port": port,
                "directory": str(tmp_path / "dashboard"),
                "obstacles": str(obstacles),
            }
        },
    )
    physics_model(model_path, stack.rig_name)
    try:
        stack.start()
        url = f"http://127.0.0.1:{port}/"
        stack.wait(lambda: _answers(url + "health"), STARTUP_TIMEOUT_S, "the dashboard to serve")
        page = browser.new_page()
        page.goto(url)
        page.wait_for_function(
            "window.cellbot.frames >= 2 && window.cellbot.state.state && window.cellbot.state.state.valid"
            " && window.cellbot.state.detection && window.cellbot.state.detection.found",
            timeout=60_000,
        )
        assert page.evaluate("window.cellbot.state.obstacles.file.length") == 1
        assert "obstacle file" in page.text_content("#obstacles-info")

        # Feasibility of the chosen path, as `cellbot track` judges it.
        page.wait_for_function("window.cellbot.state.feasibility !== null", timeout=15_000)
        page.fill("#speed", "500")
        page.dispatch_event("#speed", "change")
        page.wait_for_function(
            "document.getElementById('feasibility').textContent.includes('INFEASIBLE at 500.0 um/s')",
            timeout=15_000,
        )
        assert "auto speed" in page.text_content("#feasibility")

        # A keep-out zone dragged out 22 um ahead of the cellbot (stage +x), radius 8 um.
        start = page.evaluate("[window.cellbot.state.state.x_um, window.cellbot.state.state.y_um]")
        to_px = StageToPixel(PixelToStage.from_settings(load_rig(stack.rig_file).calibration))

        def px(dx_um: float, dy_um: float) -> tuple[float, float]:  # the sensor pixel of a stage offset
            return tuple(to_px.transform([start[0] + dx_um, start[1] + dy_um]))

        page.check("input[name=mode][value=keepout]")
        centre, rim = image_point(page, *px(22, 0)), image_point(page, *px(22, 8))
        page.mouse.move(*centre)
        page.mouse.down()
        page.mouse.move(*rim, steps=5)
        page.mouse.up()
        page.wait_for_function(
            "(window.cellbot.state.obstacles['keep-out'] || []).length === 1", timeout=15_000
        )
        zone = page.evaluate("window.cellbot.state.obstacles['keep-out'][0]")
        assert zone["radius_um"] == pytest.approx(8.0, abs=1.0)
        assert "zone 1" in page.text_content("#keepout-list")

        page.check("input[name=mode][value=goto]")
        click_image_at(page, *px(22, 1))  # inside the zone: refused, nothing starts
        page.wait_for_function(
            "window.cellbot.notices.some(n => n.op === 'goto' && !n.ok && n.text.includes('inside an obstacle'))",
            timeout=15_000,
        )
        assert page.evaluate("window.cellbot.state.job") is None
        page.fill("#goto-speed", "8")
        click_image_at(page, *px(45, 0))
        page.wait_for_function(
            "window.cellbot.notices.some(n => n.op === 'goto' && n.ok && n.text.includes('planned'))",
            timeout=15_000,
        )
        page.wait_for_function(  # the notice comes at once, the state with the plan at the next update
            "window.cellbot.state.plan_px.length >= 3", timeout=15_000
        )  # around the zone, not straight
        page.wait_for_function(
            "window.cellbot.state.job && window.cellbot.state.job.kind === 'goto' && "
            "['running', 'done'].includes(window.cellbot.state.job.state)",
            timeout=30_000,
        )
        page.evaluate("window.scrollTo(0, 0)")
        page.screenshot(path=str(SCREENSHOT.with_name("dashboard-goto.png")), full_page=True)
        page.wait_for_function(
            "window.cellbot.state.job.state === 'done' || window.cellbot.state.job.state === 'failed'",
            timeout=GOTO_TIMEOUT_S * 1000,
        )
        job = page.evaluate("window.cellbot.state.job")
        assert job["state"] == "done", job
        assert page.evaluate(
            "window.cellbot.notices.some(n => n.op === 'goto' && n.text === 'goto done: at the goal')"
        )
        end = page.evaluate("[window.cellbot.state.state.x_um, window.cellbot.state.state.y_um]")
        assert math.hypot(end[0] - start[0] - 45, end[1] - start[1]) < 10.0
        trail = np.array(page.evaluate("window.cellbot.state.trail_px"))
        gap_px = np.min(np.hypot(trail[:, 0] - zone["x_px"], trail[:, 1] - zone["y_px"]))
        assert gap_px > zone["radius_px"]  # the cellbot's centre never entered the zone
    finally:
        stack.close()
