"""The rig's node processes; `cellbot node NAME --rig FILE` runs one.

NODES maps a node name to "module:Class" so that starting one node imports
only what it needs (the vision node never loads the MPC).
"""

import importlib

NODES = {
    "link": "cellbot.nodes.link:LinkNode",
    "controller": "cellbot.nodes.controller:ControllerNode",
    "recorder": "cellbot.nodes.recorder:RecorderNode",
    "camera": "cellbot.nodes.camera:CameraNode",
    "vision": "cellbot.nodes.vision:VisionNode",
    "estimator": "cellbot.nodes.estimator:EstimatorNode",
    "dashboard": "cellbot.dashboard.node:DashboardNode",
}


def node_class(name: str):
    try:
        module, cls = NODES[name].split(":")
    except KeyError:
        raise KeyError(f"unknown node {name!r}; nodes: {', '.join(NODES)}") from None
    return getattr(importlib.import_module(module), cls)
