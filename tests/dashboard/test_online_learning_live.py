"""Online learning on the page of a live stack, in a real browser: the rig file turns it on, so the page's
"learn online" box starts ticked; Track starts a tracking job that learns the GP as it runs, and the
Online learning panel says ON, counts the samples learned and plots the held-back model error after
each of the learner's checks, from the controller node's JobStatus.

The starting model comes from a short circular training of the same scenario in lockstep (online
learning needs its GP); the error falling over a run is shown in lockstep by
tests/workflow/test_online_run.py, here that the page shows what the controller reports.
"""

from __future__ import annotations

import pytest

from cellbot.control.references import lemniscate
from cellbot.rig import load_rig
from cellbot.sim import scenario as scenarios
from cellbot.workflow import steps
from cellbot.workflow.jobs import LocalExecutor
from cellbot.workflow.lockstep import LockstepRig

from ..integration.conftest import STARTUP_TIMEOUT_S, Stack, free_port
from .test_browser_e2e import browser  # noqa: F401  (fixture)
from .test_iterate_live import _serving

pytestmark = pytest.mark.slow

# two checks need about 62 samples that pass the guard (50 for the first check's 10 held back, then 10 more
# learned); one lap of this lemniscate gives about 60 in lockstep (most periods are refused as unsteady), so
# the job runs two laps (about 40 s) and the checks come about 25 s in; slack for 2 busy cores
LEARNING_TIMEOUT_S = 90.0


def circular_model(path, rig_name: str) -> None:
    """A model from a short circular training of the stack's scenario in lockstep, learned "on this rig"."""
    rig = load_rig()
    rig.name = rig_name
    with LockstepRig(rig, scenarios.load_default(), seed=3) as session:
        _, data = steps.collect_circular(
            LocalExecutor(session, rig), path.with_name("circular.npz"), sweeps=1, steps_per_sweep=48
        )
    steps.fit_model([data], rig).save(path)


@pytest.fixture
def stack(tmp_path):
    model_path, port = tmp_path / "start-model.npz", free_port()
    stack = Stack(
        tmp_path,
        nodes=["link", "vision", "estimator", "controller"],
        control={"model": str(model_path), "online": True},
        extra={"dashboard": {"enabled": True, "port": port, "directory": str(tmp_path / "dashboard")}},
    )
    circular_model(model_path, stack.rig_name)
    try:
        yield stack.start(), port
    finally:
        stack.close()


def test_the_page_shows_online_learning_on_its_samples_and_the_model_error(stack, browser):  # noqa: F811
    stack, port = stack
    stack.wait(lambda: _serving(port), STARTUP_TIMEOUT_S, "the dashboard to serve")
    page = browser.new_page()
    page.goto(f"http://127.0.0.1:{port}/")
    page.wait_for_function(  # the controller node answers jobs
        "(() => { const s = window.cellbot.state; return window.cellbot.hello && s && s.nodes.controller"
        " && s.nodes.controller.state === 'alive'; })()",
        timeout=STARTUP_TIMEOUT_S * 1000,
    )
    assert page.is_checked("#online")  # the rig file's [control] online
    assert page.text_content("#learning-badge") == "off"  # no job yet
    page.select_option("#shape", "lemniscate")  # about 20 s a lap at 10 um/s
    page.fill("#size", "40")
    page.fill("#speed", "10")
    page.fill("#laps", "2")
    page.click("#workflow button[data-step=track]")
    try:
        page.wait_for_function(
            "(() => { const l = window.cellbot.state.learning;"
            " return l.online && l.learned > 0 && l.model_error_um_s.length >= 2; })()",
            timeout=LEARNING_TIMEOUT_S * 1000,
        )
    except Exception:
        notices = page.evaluate("window.cellbot.notices.map(n => n.text)")
        raise AssertionError(f"page notices {notices}; `cellbot up` log:\n{stack.log()}") from None
    learning = page.evaluate("window.cellbot.state.learning")
    assert learning["state"] == "running"
    assert page.text_content("#learning-badge") == "ON"
    info = page.text_content("#learning-info")
    assert (
        f"job {learning['job_id']}" in info and "samples learned" in info and "held-back model error" in info
    )
    assert all(e > 0 for _, e in learning["model_error_um_s"])
    job = page.evaluate("window.cellbot.state.job")
    lap_periods = lemniscate(40.0, 10.0).duration_s / load_rig(stack.rig_file).control.dt_s
    assert job["total"] >= 1.9 * lap_periods  # the page sent its laps
    job_log = job["log_path"]
    assert job_log.startswith(str(stack.tmp_path / "dashboard"))
