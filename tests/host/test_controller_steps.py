"""The controller node stepped one period at a time on the in-process bus, on a simulated clock."""

import dataclasses

from cellbot.bus.local_bus import LocalBus
from cellbot.bus.messages import FieldRequest, SupervisorStatus
from cellbot.nodes.controller import ControllerNode
from cellbot.rig import load_rig


def scripted_periods(periods: int, hold_from: int | None = None):
    rig = load_rig()
    rig.control = dataclasses.replace(rig.control, script="circular")
    now_ns = [0]
    bus = LocalBus(rig.bus, clock_ns=lambda: now_ns[0])
    node = ControllerNode(rig, bus)
    node.setup()
    requests = bus.subscribe(FieldRequest)
    supervisor = bus.publisher(SupervisorStatus)
    period_ns = round(rig.control.dt_s * 1e9)
    for k in range(periods):
        now_ns[0] = (k + 1) * period_ns
        if k == hold_from:
            supervisor.put(SupervisorStatus(safe=True, reason="vision lost"))
        node.run_period(None, node.clock())
    return node, requests.drain()


def test_each_period_publishes_the_scripts_command_for_the_simulated_time():
    node, requests = scripted_periods(12)
    assert len(requests) == 12 and all(r.source == "controller" and r.reason == "script" for r in requests)
    for k, request in enumerate(requests):
        step = node.script.at((k + 1) * node.period_s)  # the script's clock runs from the node's setup
        assert (request.frequency_hz, request.heading_rad, request.amplitude) == (
            step.frequency_hz,
            step.heading_rad,
            step.amplitude,
        )
        assert request.t_ns == (k + 1) * round(node.period_s * 1e9)  # stamped by the simulated clock


def test_the_script_clock_pauses_while_the_supervisor_holds_the_field_off():
    _, requests = scripted_periods(8, hold_from=4)
    headings = [r.heading_rad for r in requests]
    assert (
        headings[2] != headings[3] and len(set(headings[3:])) == 1
    )  # from the held period on, it stands still


def test_two_runs_give_the_same_requests():
    assert scripted_periods(20)[1] == scripted_periods(20)[1]
