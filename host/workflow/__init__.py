"""The paper's workflow: circular training, fit, track, iterate, report.

Steps run against any `RigSession` (session.py): the simulated rig in lockstep
(cellbot.sim.lockstep, handed in by the CLI's composition root) or a live rig
over the bus. The steps never know which.
"""
