"""The paper's workflow: circular training, fit, track, iterate, report.

Steps run against any `RigSession` (session.py): the simulated rig in lockstep
(cellbot.workflow.lockstep: the node code of the live stack on an in-process
bus, handed in by the CLI's composition root) or a live rig
over the bus. The steps never know which.
"""
