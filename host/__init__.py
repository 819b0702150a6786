"""cellbot: closed-loop MPC of magnetically actuated cellbots (host side).

Cores (vision, estimation, learning, control) are pure numerical code; nodes wrap
them for the Zenoh bus. `cellbot.protocol` is the coil-driver protocol,
`cellbot.sim` the simulated rig.
"""

__version__ = "0.1.0"
