"""Benchmarks of the vision core (collected by `cellbot bench`; never run as tests).

Each `bench_<name>(quick)` returns measured figures; the alternative it is
compared with runs side by side on the same frames. Targets: full
2448 x 2048 acquisition <= 3 ms, ROI tracking <= 0.3 ms per frame. OpenCV runs
on one thread, as in the vision node.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from .blobs import DarkBlobDetector
from .synthetic import microscope_frame
from .tracker import CellbotTracker

LAB_FRAME = (2048, 2448)  # the lab's FLIR BFS-U3-28S5M


def _timings_us(call, repeats: int) -> np.ndarray:
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    out = np.empty(repeats)
    try:
        for i in range(repeats):
            start = time.perf_counter_ns()
            call()
            out[i] = (time.perf_counter_ns() - start) / 1e3
    finally:
        cv2.setNumThreads(threads)
    return out


def _figures(prefix: str, timings_us: np.ndarray) -> dict:
    return {
        f"{prefix}median_us": float(np.median(timings_us)),
        f"{prefix}p99_us": float(np.percentile(timings_us, 99)),
    }


def _lab_frames(count: int) -> tuple[list[np.ndarray], list[tuple[float, float]]]:
    truths = [(700.0 + 37.3 * i, 1500.0 - 23.1 * i) for i in range(count)]
    return [microscope_frame(LAB_FRAME, xy, seed=i) for i, xy in enumerate(truths)], truths


def bench_vision_full_frame(quick: bool) -> dict:
    """Acquisition on a full lab frame (downscaled search + full-resolution refinement) against one
    full-resolution detector pass and against connectedComponentsWithStats on the thresholded frame."""
    frames, truths = _lab_frames(2 if quick else 4)
    repeats = 20 if quick else 100
    tracker = CellbotTracker(DarkBlobDetector())
    full_res = DarkBlobDetector()
    errors, acquire, single_pass, components = [], [], [], []
    for frame, truth in zip(frames, truths):

        def acquire_once(frame=frame):
            tracker.reset()
            return tracker.update(frame)

        track = acquire_once()
        errors.append(
            float(np.hypot(track.x_px - truth[0], track.y_px - truth[1])) if track.found else np.inf
        )
        acquire.append(_timings_us(acquire_once, repeats))
        single_pass.append(_timings_us(lambda frame=frame: full_res.detect(frame), max(repeats // 4, 3)))
        threshold = cv2.mean(frame)[0] * (1 - full_res.dark_contrast)
        components.append(
            _timings_us(
                lambda frame=frame, threshold=threshold: cv2.connectedComponentsWithStats(
                    cv2.threshold(frame, threshold, 255, cv2.THRESH_BINARY_INV)[1]
                ),
                max(repeats // 4, 3),
            )
        )
    acquire_us, single_us, cc_us = (np.concatenate(t) for t in (acquire, single_pass, components))
    return {
        "frame": f"{LAB_FRAME[1]} x {LAB_FRAME[0]}",
        **_figures("", acquire_us),
        "target_us": 3000.0,
        **_figures("full_resolution_pass_", single_us),
        **_figures("connected_components_", cc_us),
        "speedup_vs_full_resolution_pass": float(np.median(single_us) / np.median(acquire_us)),
        "speedup_vs_connected_components": float(np.median(cc_us) / np.median(acquire_us)),
        "max_position_error_px": max(errors),
    }


def bench_vision_roi_tracking(quick: bool) -> dict:
    """Tracking in the 256 px window around the last position, against a full acquisition every frame."""
    frames, truths = _lab_frames(2 if quick else 4)
    repeats = 200 if quick else 2000
    tracker = CellbotTracker(DarkBlobDetector())
    tracking, errors = [], []
    for frame, truth in zip(frames, truths):
        tracker.reset()
        tracker.update(frame)
        track = tracker.update(frame)
        errors.append(float(np.hypot(track.x_px - truth[0], track.y_px - truth[1])))
        tracking.append(_timings_us(lambda frame=frame: tracker.update(frame), repeats))
    tracking_us = np.concatenate(tracking)

    def acquire():
        tracker.reset()
        tracker.update(frames[0])

    acquire_us = _timings_us(acquire, max(repeats // 10, 10))
    return {
        **_figures("", tracking_us),
        "target_us": 300.0,
        **_figures("full_acquisition_", acquire_us),
        "speedup_vs_full_acquisition": float(np.median(acquire_us) / np.median(tracking_us)),
        "max_position_error_px": max(errors),
    }


def bench_vision_pick(quick: bool) -> dict:
    """An operator's pick (one window search around the clicked pixel, 8 px off the robot), against
    the full acquisition it replaces; and the tracker rebuild a settings update costs."""
    frames, truths = _lab_frames(2 if quick else 4)
    repeats = 200 if quick else 2000
    tracker = CellbotTracker(DarkBlobDetector())
    picking, errors = [], []
    for frame, (x, y) in zip(frames, truths):
        track = tracker.pick(frame, x + 6.0, y - 5.3)
        if track is None:
            raise RuntimeError("the tracker lost the synthetic cellbot")
        errors.append(float(np.hypot(track.x_px - x, track.y_px - y)))
        picking.append(
            _timings_us(lambda frame=frame, x=x, y=y: tracker.pick(frame, x + 6.0, y - 5.3), repeats)
        )
    pick_us = np.concatenate(picking)

    def acquire():
        tracker.reset()
        tracker.update(frames[0])

    acquire_us = _timings_us(acquire, max(repeats // 10, 10))
    detector = DarkBlobDetector(min_area_px=30)
    rebuild_us = _timings_us(lambda: CellbotTracker(detector), repeats)
    return {
        **_figures("", pick_us),
        **_figures("full_acquisition_", acquire_us),
        "speedup_vs_full_acquisition": float(np.median(acquire_us) / np.median(pick_us)),
        **_figures("retune_rebuild_", rebuild_us),
        "max_position_error_px": max(errors),
    }
