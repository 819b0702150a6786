"""A live job follows the operator (the stack of tests/integration, the simulated rig in this process):
Ctrl-C in `cellbot collect --live`, or the client killed, aborts the job and turns the field off;
`cellbot abort` aborts any job; `cellbot status --json` reports it; a job that fails inside the
controller node reports why and the node runs the next one. The field-off times are printed
(run with -s); docs/safety.md quotes them. One stack serves the module.
"""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from cellbot.bus.messages import JobStatus, SupervisorStatus
from cellbot.rig import load_rig
from cellbot.workflow.bus_session import BusExecutor, JobFailed
from cellbot.workflow.jobs import JobSpec
from cellbot.workflow.recentring import RecentringSettings
from tests.integration.conftest import STARTUP_TIMEOUT_S, Stack

pytestmark = pytest.mark.slow
NODES = ["link", "vision", "estimator", "controller"]
BOUND_S = (
    3.0  # far above the stated deadline (one control period plus the link's reply, ~0.15 s): shared machine
)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    # tolerant of a loaded machine (the emulated board answers from this process): these tests are about
    # the jobs' owner, not about lost replies or silent nodes
    s = Stack(
        tmp_path_factory.mktemp("operator"),
        nodes=NODES,
        control={"f_max_hz": 2.0},
        extra={"serial": {"reply_timeout_ms": 250}, "safety": {"node_silent_ms": 2000}},
    )
    try:
        s.start()
        verdicts = s.bus.subscribe(SupervisorStatus, newest_only=True)
        s.wait(
            lambda: (v := verdicts.get(0.1)) is not None and not v.safe,
            STARTUP_TIMEOUT_S,
            "every node running",
        )
        yield s
    finally:
        s.close()


def cellbot(stack, *args, **popen) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "cellbot.cli", *args, "--rig", str(stack.rig_file)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        **popen,
    )


def start_collect(stack, name: str) -> subprocess.Popen:
    """`cellbot collect circular --live` (32 s of field), once its field is on."""
    client = cellbot(
        stack,
        "collect",
        "circular",
        "--live",
        "--sweeps",
        "1",
        "--no-recentring",
        "--out",
        str(stack.tmp_path / f"{name}.npz"),
    )
    stack.wait(lambda: stack.field_on() or client.poll() is not None, STARTUP_TIMEOUT_S, "the job's field on")
    assert client.poll() is None, client.communicate()
    return client


def field_off_after(stack, fault) -> float:
    start = time.monotonic()
    fault()
    stack.wait(lambda: not stack.field_on(), BOUND_S + 5, "the field to go off", poll_s=0.001)
    return time.monotonic() - start


def test_ctrl_c_in_the_client_aborts_the_job_and_turns_the_field_off(stack):
    client = start_collect(stack, "interrupted")
    time.sleep(1.0)
    elapsed_s = field_off_after(stack, lambda: client.send_signal(signal.SIGINT))
    out, err = client.communicate(timeout=30)
    print(f"\nfield off {1000 * elapsed_s:.0f} ms after Ctrl-C in `cellbot collect --live`")
    assert elapsed_s < BOUND_S and stack.driver.state.name == "IDLE"
    assert client.returncode == 130 and "Traceback" not in err
    last = err.strip().splitlines()[-1]  # then what was kept of the run
    assert last.startswith("cellbot collect: interrupted: job circular aborted, field off; after "), last
    assert "interrupted.run.npz" in last


def test_a_killed_client_aborts_its_job(stack):
    client = start_collect(stack, "killed")
    time.sleep(1.0)
    elapsed_s = field_off_after(stack, lambda: client.send_signal(signal.SIGKILL))
    client.wait(10)
    print(f"\nfield off {1000 * elapsed_s:.0f} ms after SIGKILL of the client (its liveliness token gone)")
    assert elapsed_s < BOUND_S and stack.driver.state.name == "IDLE"


def test_cellbot_abort_and_status_json_on_a_running_job(stack):
    client = start_collect(stack, "aborted")
    try:
        status = cellbot(stack, "status", "--json")
        out, err = status.communicate(timeout=60)
        assert status.returncode == 0, err
        report = json.loads(out)
        supervisor = report["supervisor"]
        assert (supervisor["safe"], supervisor["reason"]) == (False, "") and "priority" in supervisor
        assert report["firmware"]["link"] == "connected" and report["firmware"]["state"] == "ACTIVE"
        assert report["job"]["kind"] == "circular" and report["job"]["state"] == "running"
        assert {name: node["state"] for name, node in report["nodes"].items()} == dict.fromkeys(
            NODES, "alive"
        )

        abort = cellbot(stack, "abort")
        out, err = abort.communicate(timeout=60)
        assert (
            abort.returncode == 0 and out.startswith("aborted job ") and out.strip().endswith("field off")
        ), err
        stack.wait(lambda: not stack.field_on(), BOUND_S, "the field off after the abort")
        _, err = client.communicate(timeout=30)
        assert client.returncode == 2 and "aborted on request" in err and "Traceback" not in err

        again = cellbot(stack, "abort")
        out, _ = again.communicate(timeout=60)
        assert again.returncode == 0 and "nothing to abort: no job is running" in out
    finally:
        if client.poll() is None:  # a failure above must not leave its job to the next test
            client.kill()
            client.wait(30)


def test_a_job_failing_in_the_controller_reports_why_and_the_node_runs_the_next(stack):
    """The run log's folder turns into a file mid-run: the job fails with the cause, the node stays up."""
    rig = load_rig(stack.rig_file)
    folder = stack.tmp_path / "gone"
    folder.mkdir()
    short = dict(sweeps=1, steps_per_sweep=8, recentring=RecentringSettings(enabled=False))
    seen = stack.bus.subscribe(JobStatus, depth=4096)
    with BusExecutor(rig) as executor:

        def pull_the_folder(k, total):
            if k >= 2 and folder.is_dir():
                folder.rmdir()
                folder.write_text("not a folder")

        with pytest.raises(JobFailed, match="run log not written to .*gone/x.npz \\(FileExistsError"):
            executor.run(JobSpec("circular", str(folder / "x.npz"), **short), on_period=pull_the_folder)
        log = executor.run(JobSpec("circular", str(stack.tmp_path / "next.npz"), **short))
    assert len(log) > 0 and (stack.tmp_path / "next.npz").exists()
    states = [m.state for m in iter(lambda: seen.get(0), None)]
    assert "failed" in states and states[-1] == "done"
    assert os.kill(stack.node_pid("controller"), 0) is None  # still running
