"""The page's path feasibility, keep-out zones and goto, at the dashboard node (no browser, no network):
each request in, its notice and state out, and what reaches the bus (the goto JobSpec on the
controller's job service, an operator STOP when the goto fails). The browser side is in
test_browser_e2e.py."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from cellbot.bus.local_bus import LocalBus
from cellbot.bus.messages import JobStatus, OperatorStop, ReferencePoint, RobotState
from cellbot.control.feasibility import top_speeds
from cellbot.dashboard import node as dashboard_node
from cellbot.dashboard.node import DashboardNode
from cellbot.dashboard.path_player import shape_path
from cellbot.errors import UserError
from cellbot.learning.model import CellbotModel
from cellbot.rig import load_rig
from cellbot.workflow.bus_session import JOB_SERVICE, JobReply
from cellbot.workflow.jobs import JobSpec, PathSpec, check_job, path_schedule

from .test_iterate_live import physics_model


class PageStandIn:
    """The node's web server as the node sees it: notices and the newest state, kept."""

    def __init__(self, **_):
        self.notices: list[dict] = []
        self.state: dict | None = None
        self.url = "http://127.0.0.1:0/"

    def start(self):
        return "127.0.0.1", 0

    def stop(self) -> None:
        pass

    def notice(self, message: dict) -> None:
        self.notices.append(message)

    def publish(self, state: dict, images) -> None:
        self.state = state


@pytest.fixture
def rig(tmp_path):
    model = tmp_path / "model.npz"
    physics_model(model, "dash")
    obstacles = tmp_path / "cells.csv"
    obstacles.write_text("x_um,y_um,radius_um\n0,60,8\n")
    path = tmp_path / "rig.toml"
    path.write_text(
        f'name = "dash"\n[control]\nmodel = "{model}"\nf_max_hz = 3.0\n'
        f'[dashboard]\nenabled = true\nport = 0\ndirectory = "{tmp_path / "runs"}"\nobstacles = "{obstacles}"\n'
    )
    return load_rig(path)


@pytest.fixture
def page(rig, monkeypatch):
    """The node on an in-process bus, a stand-in controller answering its job service."""
    monkeypatch.setattr(dashboard_node, "DashboardServer", PageStandIn)
    bus = LocalBus(rig.bus, "dashboard", clock_ns=lambda: 1)
    jobs: list[JobSpec] = []

    def controller(payload: bytes) -> bytes:
        jobs.append(JobSpec.from_json(payload.decode()))
        return JobReply(True, job_id="j1").encode()

    bus.serve(JOB_SERVICE, controller)
    node = DashboardNode(rig, bus)
    node.setup()
    stops, references = bus.subscribe(OperatorStop), bus.subscribe(ReferencePoint)
    node.jobs, node.stops, node.references_seen = jobs, stops, references
    yield node
    node.teardown()


def settle(node) -> None:
    """Until the asking thread is idle and the node's loop has taken all it sent back."""
    while True:
        node._asking.submit(lambda: None).result(timeout=60)
        items = node.inbox.drain()
        if not items:
            return
        for item in items:
            node._take(item, 1.0)


def ask(node, **request) -> dict:
    """One request as the page sends it, answered in full; its first notice (one line)."""
    seen = len(node.server.notices)
    node._request(request, "127.0.0.1", now=1.0)
    settle(node)
    notice = node.server.notices[seen]
    assert notice["op"] == request["op"] and "\n" not in notice["text"], notice
    return notice


def held_up(monkeypatch, name: str):
    """The node's `name` (its planner or feasibility check) waits for `release` once `started`."""
    started, release = threading.Event(), threading.Event()
    work = getattr(dashboard_node, name)

    def slow(*args, **kwargs):
        started.set()
        assert release.wait(timeout=60), f"{name} was never released: it ran in the node's loop"
        return work(*args, **kwargs)

    monkeypatch.setattr(dashboard_node, name, slow)
    return started, release


def robot_at(node, x_um, y_um) -> None:
    node.live.feed(RobotState(x_um=x_um, y_um=y_um, valid=True), 1.0)


def px_of(node, x_um, y_um) -> list[float]:
    return node.live.to_px.transform([x_um, y_um]).tolist()


def test_the_page_shows_the_same_feasibility_check_as_track(page, rig):
    notice = ask(page, op="feasibility", shape="circle", size_um=30.0, speed_um_s=2.0)
    shown = page.live.feasibility
    assert notice["ok"] and "feasible at 2 um/s" in notice["text"] and shown["feasible"]
    model = CellbotModel.load(rig.control.model)
    core = path_schedule(shape_path("circle", 30.0, 2.0, (0, 0)).points_um, 2.0, model, rig.control.f_max_hz)
    assert shown["auto_speed_um_s"] == round(core.auto_speed_um_s, 3) > 2.0  # the core's answer, not a copy
    assert shown["slowest_um_s"] == round(top_speeds(model, 3.0).slowest_um_s, 3)

    notice = ask(page, op="feasibility", shape="circle", size_um=30.0, speed_um_s=500.0)
    problem = page.live.feasibility["problem"]
    assert notice["ok"] and "infeasible at 500 um/s: the path needs 500.0 um/s along" in notice["text"]
    assert problem["needed_um_s"] == 500.0 and problem["available_um_s"] < 500.0
    assert 0 <= problem["direction_deg"] < 360 and problem["end_arc_um"] > problem["start_arc_um"]
    assert f"auto speed {core.auto_speed_um_s:.1f} um/s" in notice["text"]


def test_track_jobs_are_judged_by_the_same_schedule(page, rig, tmp_path, caplog):
    track = dict(kind="track", log_path=str(tmp_path / "t.npz"), model_path=rig.control.model)
    ask(page, op="feasibility", shape="circle", size_um=30.0, speed_um_s=14.0)
    schedule = check_job(JobSpec(**track, path=PathSpec("circle", 30.0, 14.0)), rig)
    assert schedule.to_dict() == {k: v for k, v in page.live.feasibility.items() if k != "path"}
    assert (schedule.problem is None) == ("too fast" not in caplog.text)  # warned only when infeasible
    with pytest.raises(UserError, match=r"--speed 500 um/s: the model reaches at most .* in any direction"):
        check_job(JobSpec(**track, path=PathSpec("circle", 30.0, 500.0)), rig)


def test_a_drawn_path_is_checked_in_the_stage_frame(page):
    drawn = [px_of(page, 0, 0), px_of(page, 40, 0), px_of(page, 40, 40)]
    notice = ask(page, op="feasibility", points_px=drawn, speed_um_s=3.0)
    assert notice["ok"] and page.live.feasibility["path"] == "drawn"
    assert page.live.feasibility["length_um"] == pytest.approx(80.0, abs=0.5)


@pytest.mark.parametrize(
    "request_, match",
    [
        (dict(shape="circle", size_um=30.0, speed_um_s=-1.0), "positive speed"),
        (dict(shape="square", size_um=30.0, speed_um_s=5.0), "not one of lemniscate, circle"),
        (dict(points_px=[[1.0, 2.0]], speed_um_s=5.0), "at least two"),
        (dict(points_px=[[1.0, 2.0], [math.nan, 3.0]], speed_um_s=5.0), "at least two"),
    ],
)
def test_bad_feasibility_requests_are_one_line_errors(page, request_, match):
    notice = ask(page, op="feasibility", **request_)
    assert not notice["ok"] and match in notice["text"]


def test_a_track_request_takes_its_laps_and_refuses_laps_that_are_not_whole_numbers(page):
    track = dict(
        op="workflow", step="track", shape="circle", size_um=30.0, speed_um_s=5.0, mode="gp_constant"
    )
    assert ask(page, **track, laps=3)["ok"]
    assert [job.path.laps for job in page.jobs] == [3]
    assert ask(page, **track)["ok"] and page.jobs[-1].path.laps == 1  # the CLI's default
    for laps, match in ((0, "below 1"), (2.5, "not an integer"), ("two", "not an integer")):
        notice = ask(page, **track, laps=laps)
        assert not notice["ok"] and match in notice["text"], notice
    assert len(page.jobs) == 2


def test_keep_out_zones_are_added_by_drag_or_radius_and_removed(page):
    scale = page.live.to_px.px_per_um
    notice = ask(
        page, op="keep_out_add", x_px=px_of(page, 50, 0)[0], y_px=px_of(page, 50, 0)[1], radius_px=10 * scale
    )
    assert notice["ok"] and "keep-out zone 1 at (50, 0) um, radius 10.0 um" in notice["text"]
    assert ask(page, op="keep_out_add", x_px=100.0, y_px=100.0, radius_um=5.0)["ok"]
    zones = page.live.obstacles["keep-out"]
    assert [round(z["radius_um"], 3) for z in zones] == [10.0, 5.0]
    assert zones[0]["radius_px"] == pytest.approx(10 * scale, abs=0.1)
    assert page.live.obstacles["file"][0]["y_um"] == 60.0  # the rig's obstacle file, drawn beside them

    for bad, match in [
        (dict(x_px=1.0, y_px=1.0, radius_um=-2.0), "positive radius"),
        (dict(x_px=math.nan, y_px=1.0, radius_um=2.0), "not finite"),
        (dict(x_px=1.0, y_px=1.0), "radius_px"),
    ]:
        notice = ask(page, op="keep_out_add", **bad)
        assert not notice["ok"] and match in notice["text"]
    assert len(page.keep_out) == 2  # nothing added by a bad request

    assert ask(page, op="keep_out_remove", number=1)["ok"] and page.keep_out == [
        pytest.approx((*page.calibration.transform([100.0, 100.0]), 5.0))
    ]
    notice = ask(page, op="keep_out_remove", number=5)
    assert not notice["ok"] and "no keep-out zone 5: there are 1" in notice["text"]
    assert ask(page, op="keep_out_remove", all=True)["ok"] and page.live.obstacles["keep-out"] == []


def test_a_goto_click_sends_the_cli_job_with_every_zone_and_draws_the_plan(page, rig):
    robot_at(page, 0.0, 0.0)
    ask(page, op="keep_out_add", x_px=px_of(page, 40, 0)[0], y_px=px_of(page, 40, 0)[1], radius_um=10.0)
    page.player.start(shape_path("circle", 20.0, 5.0, (0, 0)), 0.0, "circle")
    notice = ask(page, op="goto", x_px=px_of(page, 80, 0)[0], y_px=px_of(page, 80, 0)[1], speed_um_s=8.0)
    assert (
        notice["ok"] and "goto (80, 0) um: planned" in notice["text"] and "around 2 zone(s)" in notice["text"]
    )
    (spec,) = page.jobs
    assert spec.kind == "goto" and spec.goal_um == pytest.approx((80.0, 0.0), abs=1e-6)
    assert spec.obstacles_file == rig.dashboard.obstacles and spec.keep_out == (
        pytest.approx((40.0, 0.0, 10.0)),
    )
    assert (
        spec.path.speed_um_s == 8.0 and spec.model_path == rig.control.model and spec.mode == rig.control.mode
    )
    check_job(spec, rig)  # the controller node's own check takes it
    assert page.player.path is None  # no played path competes with the job
    plan = page.calibration.transform(np.array(page.live.plan_px))
    assert np.allclose(plan[0], (0, 0), atol=0.1) and np.allclose(plan[-1], (80, 0), atol=0.1)
    assert np.min(np.hypot(*(plan - (40.0, 0.0)).T)) > 10.0 + rig.control.robot_radius_um - 0.5  # around it


def test_bad_goto_requests_are_one_line_errors_and_start_nothing(page, rig):
    notice = ask(page, op="goto", x_px=10.0, y_px=10.0)
    assert not notice["ok"] and "no valid robot state yet" in notice["text"]
    robot_at(page, 0.0, 0.0)
    ask(page, op="keep_out_add", x_px=px_of(page, 40, 0)[0], y_px=px_of(page, 40, 0)[1], radius_um=10.0)
    for goal_um, match in [
        ((40.0, 2.0), "the goal (40.0, 2.0) um is inside an obstacle"),
        ((0.0, 58.0), "inside an obstacle"),  # the rig file's obstacle
        ((5000.0, 0.0), "outside the workspace"),
    ]:
        notice = ask(page, op="goto", x_px=px_of(page, *goal_um)[0], y_px=px_of(page, *goal_um)[1])
        assert not notice["ok"] and match in notice["text"], notice
    notice = ask(page, op="goto", x_px=1.0, y_px=1.0, speed_um_s=-3.0)
    assert not notice["ok"] and "speed_um_s" in notice["text"]
    assert page.jobs == [] and page.live.plan_px == [] and page.stops.get(0) is None


def test_a_goto_without_a_model_or_with_a_bad_obstacle_file_is_refused(page):
    robot_at(page, 0.0, 0.0)
    page.model_path = ""
    assert "goto needs a learned model" in ask(page, op="goto", x_px=1.0, y_px=1.0)["text"]
    page.model_path, page.obstacles_problem = (
        "m.npz",
        "cells.csv, line 2: radius_um = -1; give a positive radius in um",
    )
    notice = ask(page, op="goto", x_px=1.0, y_px=1.0)
    assert not notice["ok"] and "the rig's obstacle file cannot be used: cells.csv, line 2" in notice["text"]


def test_a_bad_obstacle_file_is_shown_on_the_page_not_fatal(rig, tmp_path, monkeypatch):
    monkeypatch.setattr(dashboard_node, "DashboardServer", PageStandIn)
    (tmp_path / "cells.csv").write_text("x_um,y_um\n1,2\n")
    node = DashboardNode(rig, LocalBus(rig.bus, "dashboard", clock_ns=lambda: 1))
    assert "missing radius_um" in node.obstacles_problem and "file" not in node.live.obstacles


def test_a_failed_goto_turns_the_field_off_and_says_why_in_one_line(page):
    robot_at(page, 0.0, 0.0)
    ask(page, op="goto", x_px=px_of(page, 30, 0)[0], y_px=px_of(page, 30, 0)[1])
    log_path = next(iter(page._gotos))
    robot_at(page, 12.0, 1.0)
    status = JobStatus(job_id="j1", state="failed", kind="goto", log_path=log_path, error="vision lost")
    page._follow_goto(status)
    stop = page.stops.get(0)
    assert stop is not None and stop.stop and "goto failed: vision lost" in stop.reason
    hold = page.references_seen.get(0)
    assert (hold.x_um, hold.y_um) == (12.0, 1.0)  # after Release the closed loop holds, chases nothing
    notice = page.server.notices[-1]
    assert not notice["ok"] and notice["text"].startswith("goto failed: vision lost; field off (STOP)")
    assert page._gotos == set() and page.live.plan_px == []


def test_a_goto_the_controller_refuses_is_forgotten(page):
    page.bus.serve(JOB_SERVICE, lambda payload: JobReply(False, error="a job is already running").encode())
    robot_at(page, 0.0, 0.0)
    ask(page, op="goto", x_px=px_of(page, 30, 0)[0], y_px=px_of(page, 30, 0)[1])
    assert any("refused the job: a job is already running" in n["text"] for n in page.server.notices)
    assert page._gotos == set() and page.live.plan_px == []


def test_a_goto_job_round_trips_and_its_zones_are_checked_before_it_runs(rig, tmp_path):
    spec = JobSpec(
        "goto",
        str(tmp_path / "g.npz"),
        model_path=rig.control.model,
        path=PathSpec(speed_um_s=5.0),
        goal_um=(10.0, 20.0),
        keep_out=((1.0, 2.0, 3.0),),
    )
    assert JobSpec.from_json(spec.to_json()) == spec
    bad = JobSpec.from_json(spec.to_json().replace("3.0]]", "-3.0]]"))
    with pytest.raises(UserError, match="keep-out zone 1: .* give a positive radius"):
        check_job(bad, rig)


def test_a_stop_is_handled_while_a_feasibility_check_is_still_working(page, monkeypatch):
    started, release = held_up(monkeypatch, "path_schedule")
    page._request(dict(op="feasibility", shape="circle", size_um=30.0, speed_um_s=2.0), "127.0.0.1", 1.0)
    assert started.wait(timeout=60)
    page._request(dict(op="stop"), "127.0.0.1", 1.0)  # returns: the node's loop does not wait for the check
    stop = page.stops.get(0)
    assert stop is not None and stop.stop and page.server.notices[-1]["op"] == "stop"
    assert page.live.feasibility is None  # still working
    release.set()
    settle(page)
    notice = page.server.notices[-1]
    assert notice["op"] == "feasibility" and "feasible at 2 um/s" in notice["text"]
    assert page.live.feasibility["feasible"]


def test_a_stop_while_a_goto_is_planned_drops_that_goto(page, monkeypatch):
    robot_at(page, 0.0, 0.0)
    started, release = held_up(monkeypatch, "plan_path")
    goal_px = px_of(page, 30, 0)
    page._request(dict(op="goto", x_px=goal_px[0], y_px=goal_px[1]), "127.0.0.1", 1.0)
    assert started.wait(timeout=60)
    page._request(dict(op="stop"), "127.0.0.1", 1.0)
    stop = page.stops.get(0)
    assert stop is not None and stop.stop
    release.set()
    settle(page)
    assert page.server.notices[-1]["text"] == "goto dropped: STOP pressed while planning"
    assert page.jobs == [] and page._gotos == set() and page.live.plan_px == []
    assert ask(page, op="goto", x_px=goal_px[0], y_px=goal_px[1])["ok"]  # a click after the STOP is sent
    assert len(page.jobs) == 1 and page._gotos
