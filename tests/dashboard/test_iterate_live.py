"""Iterate from the page on a live stack: the dashboard asks the controller node for a tracking job
with the rig's model, follows it to its end, refits the model on the run log in a child process
and says where the new model is; the page's next Track and Iterate use it.

The starting model is linear, built from the simulated physics' own parameters (a rough but
correctly oriented calibration, no GP), so the refit is quick; the page is driven over its
WebSocket, as the browser does (the browser itself is tested in test_browser_e2e.py).
"""

from __future__ import annotations

import asyncio
import json
import math

import aiohttp
import numpy as np
import pytest

from cellbot.learning.model import CellbotModel
from cellbot.sim import scenario as scenarios

from ..integration.conftest import STARTUP_TIMEOUT_S, Stack, free_port

F_MAX_HZ = 3.0
ITERATION_TIMEOUT_S = (
    120.0  # a 4 s lap, the job's start-up, a spawned refit process: generous on 2 busy cores
)


def physics_model(path, rig: str) -> None:
    """A linear model of the default scenario's rolling (distance per turn, rotation, axis gains)."""
    physics = scenarios.load_default().physics
    rng = np.random.default_rng(0)
    f = rng.uniform(0.5, F_MAX_HZ, 200)
    heading = rng.uniform(-math.pi, math.pi, 200)
    u = f[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    c, s = math.cos(physics.coil_to_stage_rotation_rad), math.sin(physics.coil_to_stage_rotation_rad)
    gain = (
        physics.rolling_um_per_cycle * np.diag([physics.gain_x, physics.gain_y]) @ np.array([[c, -s], [s, c]])
    )
    velocity = u @ gain.T + rng.normal(0, 0.5, u.shape)
    CellbotModel.from_samples(u, velocity, "um/s", F_MAX_HZ, metadata={"rig": rig}).save(path)


async def iterate_from_the_page(url: str, request: dict) -> list[dict]:
    """Send one request; every notice until the iteration's last word (refit done or failed)."""
    notices = []
    async with aiohttp.ClientSession() as session, session.ws_connect(url) as ws:
        await ws.send_str(json.dumps(request))
        async with asyncio.timeout(ITERATION_TIMEOUT_S):
            async for msg in ws:
                if msg.type != aiohttp.WSMsgType.TEXT:
                    continue
                data = json.loads(msg.data)
                if data.get("type") != "notice":
                    continue
                notices.append(data)
                if not data["ok"] or "refitted model" in data["text"]:
                    return notices
    return notices


@pytest.fixture
def stack_with_model(tmp_path):
    """The stack of a rig whose [control] model is the physics model, learned "on this rig"."""
    model_path, port = tmp_path / "start-model.npz", free_port()
    stack = Stack(
        tmp_path,
        nodes=["link", "vision", "estimator", "controller"],
        control={"model": str(model_path), "f_max_hz": F_MAX_HZ},
        extra={"dashboard": {"enabled": True, "port": port, "directory": str(tmp_path / "dashboard")}},
    )
    physics_model(model_path, stack.rig_name)
    try:
        yield stack.start(), str(model_path), port
    finally:
        stack.close()


def test_iterate_tracks_with_the_model_then_refits_it_and_uses_the_new_one(stack_with_model, tmp_path):
    stack, model_path, port = stack_with_model
    stack.wait(lambda: _serving(port), STARTUP_TIMEOUT_S, "the dashboard to serve")
    url = f"http://127.0.0.1:{port}/ws"
    stack.wait(
        lambda: _controller_alive(url), STARTUP_TIMEOUT_S, "the controller node (it answers jobs)", poll_s=0.5
    )
    request = {
        "op": "workflow",
        "step": "iterate",
        "shape": "circle",
        "size_um": 8.0,
        "speed_um_s": 12.0,
        "mode": "gp_constant",
    }
    notices = asyncio.run(iterate_from_the_page(url, request))
    texts = [n["text"] for n in notices]
    assert notices and notices[-1]["ok"], f"{texts}; `cellbot up` log:\n{stack.log()}"
    assert any("tracking run done" in t for t in texts)
    new_model = notices[-1]["model"]
    assert new_model.startswith(str(tmp_path / "dashboard")) and new_model.endswith("-iterate-model.npz")
    before, after = CellbotModel.load(model_path), CellbotModel.load(new_model)
    added = int(texts[-1].split("(")[1].split()[0])
    assert added > 0 and len(after.training_u) == len(before.training_u) + added
    assert asyncio.run(_state(url))["model"] == new_model  # next jobs use it


async def _state(url: str) -> dict:
    async with aiohttp.ClientSession() as session, session.ws_connect(url) as ws:
        async for msg in ws:
            if msg.type == aiohttp.WSMsgType.TEXT and json.loads(msg.data).get("type") == "state":
                return json.loads(msg.data)
    raise AssertionError("the page got no state")


def _controller_alive(url: str) -> bool:
    return asyncio.run(_state(url))["nodes"].get("controller", {}).get("state") == "alive"


def _serving(port: int) -> bool:
    import urllib.request

    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2) as response:
            return response.status == 200
    except OSError:
        return False
