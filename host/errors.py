"""The errors a user can fix, one type per layer, shared by the cores and the CLI.

Each message names the file, field or option at fault and says what to do. The
`cellbot` command prints any `CellbotError` as one line and exits with its
`exit_code` (2; 3 when a guard stopped the field; 130 for Ctrl-C), never with a traceback;
`CELLBOT_DEBUG=1` shows the traceback too. This module imports nothing, so the
cores can raise these without depending on the CLI, the bus or a device.
The protocol package keeps its own `ProtocolError` (it depends on nothing of ours).
"""


class CellbotError(Exception):
    """Something the user can fix; printed as one line."""

    exit_code = 2
    label = "error"


class UserError(CellbotError):
    """A command-line option or request that cannot be carried out as given."""


class SettingsError(CellbotError, ValueError):
    """A rig or scenario setting (file or option) that cannot be used."""


class DataError(CellbotError, ValueError):
    """A dataset, model or run log that cannot be learned from or read as given."""


class DeviceError(CellbotError):
    """A camera, serial port or other device that cannot be opened or read."""


class GuardStop(CellbotError):
    """A guard turned the field off mid-run (runaway cellbot); the message names the likely cause."""

    exit_code = 3


class Interrupted(CellbotError):
    """Ctrl-C during a run; the message says what was kept and how to use it."""

    exit_code = 130
    label = "interrupted"
