"""The link's pure core: the driver session (handshake, acks, resets) and the command gate (safety rules)."""

from .command_gate import CommandGate, Decision
from .session import DriverSession

__all__ = ["CommandGate", "Decision", "DriverSession"]
