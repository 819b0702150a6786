"""What every node does around its steps (cellbot.nodes.base.Node)."""

from cellbot.bus.local_bus import LocalBus
from cellbot.bus.messages import NodeHeartbeat
from cellbot.nodes.base import Node
from cellbot.rig import load_rig


class OneStep(Node):
    NAME = "one-step"

    def step(self) -> None:
        self.beats_before_first_step = len(self.beats)
        self.stopping.set()


def test_a_node_beats_before_its_first_step_even_at_simulated_time_zero():
    """Its first step may wait for simulated time to pass, which waits for every node to be up."""
    bus = LocalBus(load_rig().bus, clock_ns=lambda: 0)
    node = OneStep(load_rig(), bus)
    node.beats = []
    bus.subscribe(NodeHeartbeat, suffix="one-step", callback=node.beats.append)
    node.run()
    assert node.beats_before_first_step == 1 and node.beats[0].node == "one-step"
