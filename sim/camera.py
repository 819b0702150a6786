"""Bright-field microscope frames of the cellbot: what the lab camera would see.

A static scene (illumination gradient, vignetting, debris, empty cells) is built
once; each frame pastes the moving cell (a disc with a bright halo) and its dark
robot at the bot's position, adds shot and read noise, and quantises to 8 bits.
Only the requested region of interest is computed. The image frame is x right,
y DOWN, pixel centres at integer coordinates (as OpenCV's moments assume); the
stage frame is x right, y up, in um.

Two shortcuts keep a tracking-window frame cheap (the lockstep rig renders one per period):
- The cell-and-robot pattern is blurred once per 1/SUBPIXEL_STEPS px of the robot's position
  and kept, so the robot is drawn at most 1/(2 SUBPIXEL_STEPS) px from where it is.
- A frame's unit Gaussian noise is a window, at a place drawn afresh for each frame, of a field of
  NOISE_FIELD_PX^2 independent draws made once: within a frame every pixel's noise is independent, and
  two frames share a pixel's draw only when their windows line up (odds about 1 in 600,000). A
  window larger than half the field (a full frame) gets noise of its own from OpenCV's generator,
  reseeded from the renderer's seeded stream (it resets OpenCV's global RNG; nothing else here uses it).
"""

from __future__ import annotations

import cv2
import numpy as np

from cellbot.sim.scenario import CameraParams, Scenario

CAMERA_STREAM = 1  # random stream of the camera under the scenario seed (the physics uses 0)
_BLUR_REACH = 4.0  # a Gaussian blur is drawn to this many sigmas
SUBPIXEL_STEPS = 16  # the robot's drawn position is rounded to 1/16 px
NOISE_FIELD_PX = 1024  # side of the noise field that windows of up to half its side are cut from


class MicroscopeRenderer:
    """Renders uint8 (H, W) frames of the scenario's camera; `render` returns None for a dropped frame."""

    def __init__(self, scenario: Scenario, seed: int | None = None):
        self.camera: CameraParams = scenario.camera
        self.obstacles = scenario.obstacles
        c = self.camera
        seed = scenario.seed if seed is None else seed
        self._frame_rng = np.random.default_rng([seed, CAMERA_STREAM, 1])
        rot = c.stage_to_image_rotation_rad
        rotation = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
        self._stage_to_pixel = np.diag([1.0, -1.0]) @ rotation / c.um_per_px
        self._pixel_to_stage = np.linalg.inv(self._stage_to_pixel)
        self._origin_px = np.array([c.stage_origin_x_px, c.stage_origin_y_px])
        self.shape = (c.height_px, c.width_px)
        self._background = self._illumination()
        self._draw_static_scene(np.random.default_rng([seed, CAMERA_STREAM, 0]))
        self._sigma = self._noise_sigma(self._background)
        self._noise_field: np.ndarray | None = None  # drawn at the first frame small enough to use it
        self._patterns: dict[tuple[int, int], np.ndarray] = {}  # transmission per sub-pixel position

    # ---- frames --------------------------------------------------------------------

    def stage_to_pixel(self, position_um) -> np.ndarray:
        return np.asarray(position_um, dtype=float) @ self._stage_to_pixel.T + self._origin_px

    def pixel_to_stage(self, pixel) -> np.ndarray:
        return (np.asarray(pixel, dtype=float) - self._origin_px) @ self._pixel_to_stage.T

    def render(self, position_um, roi: tuple[int, int, int, int] | None = None) -> np.ndarray | None:
        """The frame with the robot at stage `position_um`; `roi` = (x, y, width, height) px renders only that."""
        x0, y0, width, height = self._checked_roi(roi)
        dropped = self._frame_rng.random() < self.camera.drop_probability
        noise_seed = int(self._frame_rng.integers(2**31))
        if dropped:
            return None
        rows, cols = slice(y0, y0 + height), slice(x0, x0 + width)
        noise = None
        if self._sigma is not None:
            noise = self._unit_noise(height, width, noise_seed)
            image = cv2.add(cv2.multiply(noise, self._sigma[rows, cols]), self._background[rows, cols])
        else:
            image = self._background[rows, cols].copy()
        self._paste_cellbot(image, noise, x0, y0, self.stage_to_pixel(position_um))
        np.clip(image, 0.0, 255.0, out=image)
        return cv2.convertScaleAbs(image)  # rounds; saturation is already done

    def _unit_noise(self, height: int, width: int, seed: int) -> np.ndarray:
        """Independent unit Gaussian noise (height, width) float32 for one frame (see the module's docstring)."""
        if max(height, width) > NOISE_FIELD_PX // 2:
            noise = np.empty((height, width), np.float32)
            cv2.setRNGSeed(seed)
            cv2.randn(noise, 0.0, 1.0)  # type: ignore[call-overload]  # OpenCV's stubs: mean, stddev as arrays
            return noise
        if self._noise_field is None:
            self._noise_field = np.empty((NOISE_FIELD_PX, NOISE_FIELD_PX), np.float32)
            cv2.setRNGSeed(seed)
            cv2.randn(self._noise_field, 0.0, 1.0)  # type: ignore[call-overload]
        top, left = (
            seed % (NOISE_FIELD_PX - height + 1),
            (seed // NOISE_FIELD_PX) % (NOISE_FIELD_PX - width + 1),
        )
        return self._noise_field[top : top + height, left : left + width]

    def _checked_roi(self, roi):
        if roi is None:
            return 0, 0, self.camera.width_px, self.camera.height_px
        x0, y0, width, height = (int(v) for v in roi)
        if (
            width < 1
            or height < 1
            or x0 < 0
            or y0 < 0
            or x0 + width > self.camera.width_px
            or y0 + height > self.camera.height_px
        ):
            raise ValueError(
                f"roi {tuple(roi)} (x, y, width, height) is not inside the "
                f"{self.camera.width_px} x {self.camera.height_px} frame; clip it to the frame"
            )
        return x0, y0, width, height

    def _paste_cellbot(self, image, noise, x0: int, y0: int, robot_px: np.ndarray) -> None:
        """Multiply the cell-and-robot transmission into `image` (whose top-left pixel is x0, y0)."""
        steps = np.round(np.asarray(robot_px) * SUBPIXEL_STEPS).astype(int)
        whole, key = steps // SUBPIXEL_STEPS, (int(steps[0] % SUBPIXEL_STEPS), int(steps[1] % SUBPIXEL_STEPS))
        pattern = self._patterns.get(key)
        if pattern is None:
            pattern = self._patterns[key] = self._transmission(np.array(key) / SUBPIXEL_STEPS)
        patch = _Patch(whole, pattern.shape[0] // 2, x0, y0, image.shape)
        if patch.empty:
            return
        clean = self._background[patch.frame_rows, patch.frame_cols] * patch.crop(pattern)
        if noise is not None:
            clean += noise[patch.image_rows, patch.image_cols] * self._noise_sigma(clean)
        image[patch.image_rows, patch.image_cols] = clean

    def _transmission(self, robot_px: np.ndarray) -> np.ndarray:
        """The blurred cell-and-robot transmission for a robot at `robot_px` (each 0..1): a square centred
        on pixel (0, 0), so it fits any robot whose position has the same fraction of a pixel."""
        c = self.camera
        offset_um = np.array([c.robot_offset_x_um, c.robot_offset_y_um])
        cell_px = robot_px - offset_um @ self._stage_to_pixel.T
        reach = max(np.hypot(*(robot_px - cell_px)) + c.robot_diameter_um / 2, c.cell_diameter_um / 2)
        reach = reach / c.um_per_px + 3 * c.halo_width_um / c.um_per_px + _BLUR_REACH * c.blur_sigma_px + 2
        half = int(np.ceil(reach))
        square = _Patch((0, 0), half, -half, -half, (2 * half + 1, 2 * half + 1))
        contrast = self._cell_contrast(square.distance_to(cell_px))
        contrast += c.robot_contrast * _disc(
            square.distance_to(robot_px), c.robot_diameter_um / 2 / c.um_per_px
        )
        return (1.0 + _blurred(contrast, c.blur_sigma_px)).astype(np.float32)

    # ---- the static scene -------------------------------------------------------------

    def _illumination(self) -> np.ndarray:
        c = self.camera
        x = (np.arange(c.width_px, dtype=np.float32) - c.width_px / 2) / (c.width_px / 2)
        y = (np.arange(c.height_px, dtype=np.float32) - c.height_px / 2) / (c.height_px / 2)
        gradient = 1.0 + c.gradient_x * x[None, :] + c.gradient_y * y[:, None]
        vignette = 1.0 - c.vignetting * (x[None, :] ** 2 + y[:, None] ** 2) / 2.0
        return (c.background_level * gradient * vignette).astype(np.float32)

    def _draw_static_scene(self, rng: np.random.Generator) -> None:
        c = self.camera
        size = np.array([c.width_px, c.height_px])
        for _ in range(c.debris_count):
            center = rng.uniform(0, size)
            radius = rng.uniform(0.3, 1.0) * c.debris_diameter_um / 2 / c.um_per_px
            strength = rng.uniform(0.3, 1.0) * c.debris_contrast
            self._multiply_static(
                center,
                radius + _BLUR_REACH * (c.blur_sigma_px + radius / 2) + 2,
                lambda patch, at=center, r=radius, s=strength: s * _disc(patch.distance_to(at), r),
                extra_blur_px=radius / 2,
            )
        cell_reach = c.cell_diameter_um / 2 / c.um_per_px + 3 * c.halo_width_um / c.um_per_px
        for _ in range(c.distractor_cell_count):
            center = rng.uniform(0, size)
            self._multiply_static(
                center,
                cell_reach + _BLUR_REACH * c.blur_sigma_px + 2,
                lambda patch, at=center: self._cell_contrast(patch.distance_to(at)),
            )
        o = self.obstacles
        for x_um, y_um, radius_um in zip(
            o.x_um, o.y_um, o.radius_um
        ):  # obstacle cells, where the physics has them
            center = self.stage_to_pixel((x_um, y_um))
            reach = (radius_um + 3 * c.halo_width_um) / c.um_per_px + _BLUR_REACH * c.blur_sigma_px + 2
            self._multiply_static(
                center,
                reach,
                lambda patch, at=center, r=radius_um: self._cell_contrast(patch.distance_to(at), r),
            )

    def _multiply_static(self, center, reach: float, contrast_of, extra_blur_px: float = 0.0) -> None:
        patch = _Patch(center, reach, 0, 0, self.shape)
        if patch.empty:
            return
        sigma = float(np.hypot(self.camera.blur_sigma_px, extra_blur_px))
        transmission = 1.0 + _blurred(contrast_of(patch), sigma)
        self._background[patch.frame_rows, patch.frame_cols] *= patch.crop(transmission)

    def _cell_contrast(self, distance_px: np.ndarray, radius_um: float | None = None) -> np.ndarray:
        """A cell's darker interior and bright halo; radius_um None: the cellbot's cell."""
        c = self.camera
        radius = (c.cell_diameter_um / 2 if radius_um is None else radius_um) / c.um_per_px
        halo = c.halo_width_um / c.um_per_px
        return c.cell_interior_contrast * _disc(distance_px, radius) + c.halo_contrast * np.exp(
            -0.5 * ((distance_px - radius) / halo) ** 2
        )

    def _noise_sigma(self, level: np.ndarray) -> np.ndarray | None:
        """Per-pixel noise std (grey levels) for clean `level`; None when the scenario has no noise."""
        c = self.camera
        if not c.shot_noise and c.read_noise_levels == 0:
            return None
        shot = level / np.float32(c.electrons_per_level) if c.shot_noise else np.zeros_like(level)
        return np.sqrt(shot + np.float32(c.read_noise_levels**2)).astype(np.float32)


class _Patch:
    """A square of pixels around a sub-pixel centre, clipped to an image that starts at (x0, y0) of the frame."""

    def __init__(self, center_px, reach_px: float, x0: int, y0: int, image_shape):
        cx, cy = (int(np.floor(v)) for v in center_px)
        half = int(np.ceil(reach_px))
        self.left, self.top = cx - half, cy - half
        self.size = 2 * half + 1
        left, right = max(self.left, x0), min(self.left + self.size, x0 + image_shape[1])
        top, bottom = max(self.top, y0), min(self.top + self.size, y0 + image_shape[0])
        self.empty = left >= right or top >= bottom
        self.frame_rows, self.frame_cols = slice(top, bottom), slice(left, right)
        self.image_rows, self.image_cols = slice(top - y0, bottom - y0), slice(left - x0, right - x0)
        self._rows = slice(top - self.top, bottom - self.top)
        self._cols = slice(left - self.left, right - self.left)

    def distance_to(self, point_px) -> np.ndarray:
        """Distance (size, size) from each patch pixel centre to `point_px`."""
        offsets = np.arange(self.size, dtype=np.float32)
        dx = (self.left + offsets - np.float32(point_px[0]))[None, :]
        dy = (self.top + offsets - np.float32(point_px[1]))[:, None]
        return np.sqrt(dx * dx + dy * dy)

    def crop(self, values: np.ndarray) -> np.ndarray:
        return values[self._rows, self._cols]


def _disc(distance_px: np.ndarray, radius_px: float) -> np.ndarray:
    """Antialiased disc: the fraction of each pixel inside the radius, to first order."""
    return np.clip(radius_px + 0.5 - distance_px, 0.0, 1.0)


def _blurred(values: np.ndarray, sigma_px: float) -> np.ndarray:
    if sigma_px <= 0:
        return values
    return cv2.GaussianBlur(values.astype(np.float32), (0, 0), sigma_px, borderType=cv2.BORDER_REPLICATE)
