"""`cellbot node NAME`: run one node process (the supervisor starts them this way)."""

from __future__ import annotations

from . import NODES, node_class


def register(sub) -> None:
    parser = sub.add_parser("node", help="run one node of the rig (normally started by `cellbot up`)")
    parser.add_argument("name", choices=sorted(NODES) or None)
    parser.add_argument("--rig", default=None, help="rig file (default: the simulated rig)")
    parser.set_defaults(func=_run)


def _run(args) -> int:
    from ..bus.zenoh_bus import BusUnavailable
    from ..errors import UserError
    from ..rig import SettingsError, load_rig
    from .base import run_node

    try:
        run_node(node_class(args.name), load_rig(args.rig))
    except (SettingsError, BusUnavailable) as exc:
        raise UserError(str(exc)) from None
    return 0
