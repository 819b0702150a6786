"""Benchmarks of the dashboard's per-update work (collected by `cellbot bench`; never run as tests).

One page update at stream_fps costs: encoding the overview and the zoom, the mask
preview, the candidates search and the state's JSON. Alternatives side by side:
PNG instead of JPEG for the overview (lossless, what a naive page would send) and
the raw pixels' size; the page's budget is a small part of the node's 1 / stream_fps.
And the STOP round trip through the real server: WebSocket request in, notice out.
"""

from __future__ import annotations

import asyncio
import json
import time

import aiohttp
import cv2
import numpy as np

from ..bus.messages import Detection, ReferencePoint, RobotState
from ..vision.blobs import DarkBlobDetector
from ..vision.calibration import PixelToStage
from ..vision.synthetic import microscope_frame
from .access import AccessPolicy
from .frame_stream import FrameEncoder, Window, candidates, mask_preview
from .live_state import LiveState, StageToPixel
from .server import DashboardServer

LAB_FRAME = (2048, 2448)  # the lab's FLIR BFS-U3-28S5M


def _timed_us(call, repeats: int) -> np.ndarray:
    out = np.empty(repeats)
    for i in range(repeats):
        start = time.perf_counter_ns()
        call()
        out[i] = (time.perf_counter_ns() - start) / 1e3
    return out


def _stats(prefix: str, t_us: np.ndarray) -> dict:
    return {
        f"{prefix}median_us": round(float(np.median(t_us)), 1),
        f"{prefix}p99_us": round(float(np.percentile(t_us, 99)), 1),
    }


def _lab_frame() -> np.ndarray:
    return microscope_frame(LAB_FRAME, (1224.0, 1024.0), seed=0)


def bench_frame_update(quick: bool) -> dict:
    """Per page update on a lab-size frame: JPEG overview + zoom, mask preview, candidates; PNG alongside."""
    repeats = 10 if quick else 60
    pixels = _lab_frame()
    cv2.setNumThreads(1)
    encoder = FrameEncoder()  # the rig file's defaults
    detector = DarkBlobDetector()
    full, zoom, _ = encoder.encode(pixels, (1224.0, 1024.0))
    small = cv2.resize(pixels, (640, 535), interpolation=cv2.INTER_AREA)
    png = cv2.imencode(".png", small)[1]
    window = Window.around(pixels.shape, (1224.0, 1024.0), 128)
    figures: dict[str, float] = {
        "overview_jpeg_bytes": len(full),
        "zoom_jpeg_bytes": len(zoom),
        "overview_png_bytes": int(png.size),
        "raw_frame_bytes": int(pixels.size),
    }
    figures.update(
        _stats("encode_jpeg_", _timed_us(lambda: encoder.encode(pixels, (1224.0, 1024.0)), repeats))
    )
    figures.update(
        _stats(
            "encode_png_overview_",
            _timed_us(
                lambda: cv2.imencode(".png", cv2.resize(pixels, (640, 535), interpolation=cv2.INTER_AREA)),
                repeats,
            ),
        )
    )
    figures.update(
        _stats("mask_preview_", _timed_us(lambda: mask_preview(pixels, window, detector), repeats))
    )
    figures.update(_stats("candidates_", _timed_us(lambda: candidates(pixels, detector), repeats)))
    figures["png_over_jpeg_bytes"] = round(figures["overview_png_bytes"] / figures["overview_jpeg_bytes"], 2)
    return figures


def bench_state_json(quick: bool) -> dict:
    """The state snapshot with a full trail and error history (600 points each) as JSON."""
    live = LiveState(StageToPixel(PixelToStage(um_per_px=0.345, origin_px=(1224.0, 1024.0))))
    for i in range(600):
        live.feed(Detection(found=True, x_px=1000.0 + i * 0.3, y_px=900.0), i * 0.1)
        live.feed(ReferencePoint(x_um=i * 0.1, y_um=0.0), i * 0.1)
        live.feed(RobotState(x_um=i * 0.1, y_um=1.0, valid=True), i * 0.1)

    def snapshot() -> str:
        return json.dumps(live.snapshot(60.0), separators=(",", ":"))

    return {
        "state_bytes": len(snapshot()),
        **_stats("snapshot_json_", _timed_us(snapshot, 50 if quick else 500)),
    }


def bench_websocket_round_trip(quick: bool) -> dict:
    """A request over the WebSocket to the node side and its notice back (the STOP button's first hop)."""
    repeats = 50 if quick else 500
    server: DashboardServer

    def on_request(req: dict, peer: str) -> None:
        server.notice({"type": "notice", "op": req["op"], "ok": True, "text": ""})

    server = DashboardServer(policy=AccessPolicy(), on_request=on_request, hello={}, port=0)
    server.start()

    async def run() -> np.ndarray:
        out = np.empty(repeats)
        async with aiohttp.ClientSession() as session:
            async with session.ws_connect(f"http://127.0.0.1:{server.port}/ws") as ws:
                await ws.receive()  # hello
                for i in range(repeats):
                    start = time.perf_counter_ns()
                    await ws.send_str('{"op":"ping"}')
                    await ws.receive()
                    out[i] = (time.perf_counter_ns() - start) / 1e3
        return out

    try:
        return _stats("round_trip_", asyncio.run(run()))
    finally:
        server.stop()


def bench_page_requests(quick: bool) -> dict:
    """What a page's feasibility check and goto plan cost: a 120 um lemniscate judged against a GP model's
    top speeds (72 directions, 865 commands), and the goto's plan around 10 keep-out circles. Tenths of a
    second: why the node works them out on its asking thread, not in its loop (a STOP queued behind one
    would wait for it)."""
    from ..control.constraints import KeepOutCircle, Workspace
    from ..control.planner import plan_path
    from ..control.references import lemniscate
    from ..learning.gaussian_process import BinnedGaussianProcess
    from ..learning.model import CellbotModel
    from ..workflow.jobs import path_schedule

    repeats = 5 if quick else 30
    rng = np.random.default_rng(0)
    radius, angle = 5.0 * np.sqrt(rng.random(600)), rng.uniform(0, 2 * np.pi, 600)
    u = np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])
    gain = np.array([[-1.2, -14.0], [-12.5, 0.8]])  # rotated and flipped like the lab data
    velocity = u @ gain.T + 2.0 * np.sin(u[:, ::-1]) + rng.normal(scale=0.5, size=u.shape)
    model = CellbotModel.from_samples(u, velocity, "um/s", 5.0, gaussian_process=BinnedGaussianProcess())
    points = lemniscate(120.0, 15.0).points_um
    circles = tuple(
        KeepOutCircle((float(40.0 + 25.0 * i), float(rng.uniform(-30, 30))), float(rng.uniform(5, 12)))
        for i in range(10)
    )
    workspace = Workspace((-400.0, -300.0, 400.0, 300.0), circles, robot_radius_um=10.0)
    return {
        "path_points": len(points),
        "obstacles": len(circles),
        **_stats("feasibility_", _timed_us(lambda: path_schedule(points, 15.0, model, 5.0), repeats)),
        **_stats("goto_plan_", _timed_us(lambda: plan_path((0.0, 0.0), (320.0, 0.0), workspace), repeats)),
    }
