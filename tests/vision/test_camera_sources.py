"""Camera sources: files and image sequences, GenICam through harvesters, and clear errors for missing cameras."""

import sys
import types

import cv2
import numpy as np
import pytest

from cellbot.cli import main
from cellbot.errors import CellbotError
from cellbot.nodes.camera import CameraError, open_source
from cellbot.rig import CameraSettings


def source(spec: str, **kwargs):
    return open_source(CameraSettings(source=spec, fps=1000.0, **kwargs))


def write_images(folder, count=3):
    for i in range(count):
        cv2.imwrite(str(folder / f"frame{i:03d}.png"), np.full((40, 60), 10 + 50 * i, np.uint8))


def test_image_sequence_is_read_in_order_then_ends(tmp_path):
    write_images(tmp_path)
    src = source(f"file:{tmp_path}/*.png")
    levels = []
    while (got := src.read()) is not None:
        pixels, x, y = got
        assert pixels.shape == (40, 60) and pixels.dtype == np.uint8 and (x, y) == (0, 0)
        levels.append(int(pixels[0, 0]))
    assert levels == [10, 60, 110]


def test_roi_is_cropped_and_reported_as_the_frame_offset(tmp_path):
    write_images(tmp_path, 1)
    pixels, x, y = source(f"file:{tmp_path}/*.png", roi=[5, 7, 20, 10]).read()
    assert pixels.shape == (10, 20) and (x, y) == (5, 7)


def test_roi_larger_than_the_frame_is_a_clear_error(tmp_path):
    write_images(tmp_path, 1)
    with pytest.raises(CameraError, match=r"roi \[50, 0, 20, 10\] does not fit the 60 x 40 frame"):
        source(f"file:{tmp_path}/*.png", roi=[50, 0, 20, 10]).read()


def test_video_file_gives_gray_frames(tmp_path):
    path = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48), isColor=False)
    for i in range(4):
        writer.write(np.full((48, 64), 40 * i, np.uint8))
    writer.release()
    src = source(f"file:{path}")
    frames = []
    while (got := src.read()) is not None:
        frames.append(got[0])
    src.close()
    assert len(frames) == 4 and all(f.ndim == 2 for f in frames)
    assert [round(float(f.mean()) / 40) for f in frames] == [0, 1, 2, 3]


@pytest.mark.parametrize(
    "spec, message",
    [
        ("file:/no/such/run.avi", "'file:/no/such/run.avi': no such file"),
        ("file:/no/such/dir/*.png", "no file matches"),
        ("opencv:97", "'opencv:97': cannot open it; check that the camera is connected"),
        ("sim", "the simulator publishes frames"),
        ("usb3:0", "is not one of sim, opencv"),
    ],
)
def test_missing_camera_or_file_is_a_one_line_user_error(spec, message):
    with pytest.raises(CellbotError, match=message) as info:
        source(spec)
    assert "\n" not in str(info.value)


def test_undecodable_video_is_a_clear_error(tmp_path):
    path = tmp_path / "notes.avi"
    path.write_text("not a video")
    with pytest.raises(CameraError, match="OpenCV cannot decode it"):
        source(f"file:{path}")


def test_genicam_without_harvesters_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "harvesters", None)
    monkeypatch.setitem(sys.modules, "harvesters.core", None)
    with pytest.raises(CameraError, match=r"needs the harvesters package: pip install 'cellbot\[genicam\]'"):
        source("genicam")


class FakeNode:
    def __init__(self, fake, name):
        self._fake, self._name = fake, name

    @property
    def value(self):
        return None

    @value.setter
    def value(self, v):
        if self._name in self._fake.read_only:
            raise RuntimeError(f"{self._name} is not writable")
        self._fake.features.append((self._name, v))


class FakeHarvesters:
    """Stands in for harvesters.core: records the features set and serves one Mono8 buffer."""

    def __init__(self):
        self.features, self.devices, self.events, self.read_only = [], ["BFS-U3-28S5M"], [], set()
        fake = self

        class Acquirer:
            class remote_device:
                class node_map:
                    def __getattr__(self, name):
                        return FakeNode(fake, name)

                node_map = node_map()

            def start(self):
                fake.events.append("start")

            def fetch(self, timeout):
                buffer = types.SimpleNamespace(
                    payload=types.SimpleNamespace(
                        components=[
                            types.SimpleNamespace(data=np.arange(12, dtype=np.uint8), width=4, height=3)
                        ]
                    )
                )

                class Context:
                    def __enter__(self):
                        return buffer

                    def __exit__(self, *exc):
                        fake.events.append("queued")

                return Context()

            def stop(self):
                fake.events.append("stop")

            def destroy(self):
                fake.events.append("destroy")

        class Harvester:
            def add_file(self, path):
                fake.events.append(("cti", path))

            def update(self):
                self.device_info_list = list(fake.devices)

            def create(self, key):
                fake.events.append(("create", key))
                return Acquirer()

            def reset(self):
                fake.events.append("reset")

        self.module = types.SimpleNamespace(Harvester=Harvester)


@pytest.fixture
def harvesters(monkeypatch, tmp_path):
    fake = FakeHarvesters()
    monkeypatch.setitem(sys.modules, "harvesters", types.ModuleType("harvesters"))
    monkeypatch.setitem(sys.modules, "harvesters.core", fake.module)
    (tmp_path / "FLIR_GenTL.cti").write_text("producer")
    monkeypatch.setenv("GENICAM_GENTL64_PATH", str(tmp_path))
    return fake


def test_genicam_sets_format_exposure_rate_and_roi_then_fetches_frames(harvesters, tmp_path):
    src = source("genicam:1234", exposure_us=20000.0, roi=[8, 16, 640, 480])
    assert ("create", {"serial_number": "1234"}) in harvesters.events
    assert ("cti", str(tmp_path / "FLIR_GenTL.cti")) in harvesters.events
    assert harvesters.features == [
        ("PixelFormat", "Mono8"),
        ("ExposureAuto", "Off"),
        ("ExposureTime", 20000.0),
        ("AcquisitionFrameRateEnable", True),
        ("AcquisitionFrameRate", 1000.0),
        ("OffsetX", 0),
        ("OffsetY", 0),
        ("Width", 640),
        ("Height", 480),
        ("OffsetX", 8),
        ("OffsetY", 16),
    ]
    pixels, x, y = src.read()
    assert pixels.shape == (3, 4) and (x, y) == (8, 16) and "queued" in harvesters.events
    src.close()
    assert harvesters.events[-3:] == ["stop", "destroy", "reset"]


def test_genicam_feature_the_camera_refuses_is_named_and_the_camera_released(harvesters):
    harvesters.read_only = {"AcquisitionFrameRate"}
    with pytest.raises(CameraError, match=r"cannot set AcquisitionFrameRate = 1000.0 .*change \[camera\]"):
        source("genicam")
    assert harvesters.events[-3:] == ["stop", "destroy", "reset"]


def test_genicam_without_a_camera_or_producer_is_a_clear_error(harvesters, monkeypatch):
    harvesters.devices = []
    with pytest.raises(CameraError, match="no camera found; check the USB3 cable"):
        source("genicam")
    monkeypatch.setenv("GENICAM_GENTL64_PATH", "/no/such/dir")
    with pytest.raises(CameraError, match=r"no GenTL producer \(.cti\) found"):
        source("genicam")


@pytest.mark.parametrize(
    "name, message",
    [
        ("/no/such/run.avi", "camera source 'file:/no/such/run.avi': no such file"),
        ("{d}/one.png", "is a single image, not a recording; give a video file or a glob of images"),
        ("{d}/empty.avi", "OpenCV cannot decode it"),
    ],
)
def test_cellbot_node_camera_with_a_file_it_cannot_play_exits_2_with_one_line(
    tmp_path, capsys, name, message
):
    """Never a silent exit 0: a missing file, a single image, a video without a frame."""
    import socket

    from cellbot.bus.zenoh_bus import Bus, BusConfig

    cv2.imwrite(str(tmp_path / "one.png"), np.zeros((32, 32), np.uint8))
    writer = cv2.VideoWriter(str(tmp_path / "empty.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 32))
    writer.release()  # a valid container with no frame in it
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        router = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    rig = tmp_path / "rig.toml"
    rig.write_text(
        f'name = "t"\n[bus]\nrouter = "{router}"\n[camera]\nsource = "file:{name.format(d=tmp_path)}"\n'
    )
    with Bus(BusConfig(rig="t", router=router), "router", as_router=True):
        assert main(["node", "camera", "--rig", str(rig)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err, err
