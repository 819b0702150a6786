"""The controller node stepped one period at a time on the in-process bus, on a simulated clock."""

import dataclasses
import queue
import threading

from cellbot.bus.clock import SimulatedClock
from cellbot.bus.local_bus import LocalBus
from cellbot.bus.messages import ClockAck, FieldRequest, RobotState, SimClock, SupervisorStatus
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


def test_on_the_simulated_clock_a_state_that_comes_before_its_time_starts_the_period_at_its_time():
    """A state made from the simulator's frame at t can reach the controller before SimClock(t) does;
    the period it starts (and the command it sends) must be at t, not at the controller's older now."""
    rig = load_rig()
    rig.control = dataclasses.replace(rig.control, script="circular")
    clock = SimulatedClock()
    bus = LocalBus(rig.bus, clock_ns=clock.now_ns)
    bus.clock = clock
    clock.attach(bus, "controller")
    acks: queue.Queue = queue.Queue()  # a plain queue: waits on the bus's clock would count as the node's
    bus.subscribe(ClockAck, suffix="controller", callback=acks.put)
    node = ControllerNode(rig, bus)
    node.setup()
    requests: list[FieldRequest] = []
    bus.subscribe(FieldRequest, callback=requests.append)
    ticks, states = bus.publisher(SimClock), bus.publisher(RobotState)
    ms = 1_000_000

    def idle_at(t_ns: int) -> ClockAck | None:
        """The controller's next ack at t_ns (None if it sends none within a few seconds)."""
        try:
            while (ack := acks.get(timeout=5.0)).t_ns != t_ns:
                pass
            return ack
        except queue.Empty:
            return None

    stepping = threading.Thread(target=lambda: [node.step() for _ in range(2)], daemon=True)
    stepping.start()
    first = idle_at(0)  # the first period ran at 0; the next state's window opens at 0.8 periods
    assert first is not None and first.next_ns == 80 * ms
    ticks.put(SimClock(t_ns=80 * ms))
    assert idle_at(80 * ms) is not None  # waiting for a state
    ticks.put(SimClock(t_ns=95 * ms))  # delivered at once: the controller's now is 95 ms
    states.put(RobotState(t_ns=100 * ms, x_um=0.0, y_um=0.0, valid=True))  # before SimClock(100 ms)
    waits = idle_at(95 * ms)
    ticks.put(SimClock(t_ns=100 * ms))
    stepping.join(timeout=10.0)
    assert waits is not None and waits.next_ns == 100 * ms, "the period did not wait for the state's time"
    assert [r.t_ns for r in requests] == [0, 100 * ms]
