"""The recorder node and the log format: every topic of the rig into one MCAP file.

Format choices (read any log with `cellbot replay --list FILE`, or open it in
Foxglove: README "Recordings"):
- One channel per bus key (`cellbot/<rig>/<topic>`), every one with a schema
  Foxglove understands. JSON messages keep their bytes as published, with
  message encoding "json" and a JSON Schema built from the message dataclass.
  Camera frames are stored as `foxglove.RawImage` (JSON, mono8 pixels in base64)
  with the frame's sensor offset and sequence number beside the standard fields;
  `read_log` turns them back into the bus's Frame encoding, so a replay is exact.
  Keys of no known type are kept as `cellbot.OpaqueBytes` (the bytes in base64).
- Frames at a bounded rate: at most `recorder.frame_rate_hz` (a full 2448 x 2048
  frame is 5 MB: 10 fps would write about 50 MB/s).
- A full disk never stops the rig: the recorder checks the free space of its
  directory at start and at every flush, and below `recorder.min_free_mb` (or on
  a failed write) it closes the log cleanly, records nothing more, and says so
  in its heartbeat's warning, which the supervisor logs and `cellbot status` shows.
- Crash safety: the file is written unchunked and flushed to the OS every
  `recorder.flush_ms`, so a SIGKILL of the recorder loses at most that much.
  A killed recorder leaves no summary or footer; `read_log` reads records in
  order and stops cleanly at the torn end, so such a file replays like any other.
- The rig file the run used is attached as "rig.toml"; log_time is wall-clock
  nanoseconds at receipt (publish_time the same), the message's own t_ns is in it.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import logging
import shutil
import struct
import time
import types
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, cast

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.writer import Writer

from ..bus.messages import ALL_TYPES, BusMessageError, Frame, NodeHeartbeat
from ..bus.zenoh_bus import Inbox
from ..errors import DataError
from .base import Node

log = logging.getLogger("cellbot.recorder")

LOG_PROFILE = "cellbot"
LOG_FORMAT_VERSION = "2"  # 2: frames as foxglove.RawImage, opaque keys as cellbot.OpaqueBytes
IMAGE_SCHEMA = "foxglove.RawImage"
OPAQUE_SCHEMA = "cellbot.OpaqueBytes"
_JSON_TYPES = {bool: "boolean", int: "integer", float: "number", str: "string", dict: "object", list: "array"}
_TIME = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
}
# Foxglove's JSON form of foxglove.RawImage, plus the cellbot Frame's own header fields.
IMAGE_JSON_SCHEMA = json.dumps(
    {
        "title": IMAGE_SCHEMA,
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "width": {"type": "integer"},
            "height": {"type": "integer"},
            "encoding": {"type": "string"},
            "step": {"type": "integer"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "t_ns": {"type": "integer"},
            "seq": {"type": "integer"},
            "roi_x": {"type": "integer"},
            "roi_y": {"type": "integer"},
        },
    }
).encode()
OPAQUE_JSON_SCHEMA = json.dumps(
    {
        "title": OPAQUE_SCHEMA,
        "type": "object",
        "properties": {"data": {"type": "string", "contentEncoding": "base64"}},
    }
).encode()
FRAME_ID = "camera"


class LogError(DataError):
    """A file that is not a cellbot log."""


@dataclass(frozen=True)
class LogRecord:
    key: str  # full bus key, cellbot/<rig>/<topic>
    log_time_ns: int
    data: bytes
    schema: str  # message type name ("" for opaque bytes)


def message_type_for(topic: str):
    """The bus message type published on `topic` (below cellbot/<rig>/), or None."""
    for msg_type in ALL_TYPES:
        if topic == msg_type.TOPIC or (msg_type is NodeHeartbeat and topic.startswith(msg_type.TOPIC + "/")):
            return msg_type
    return None


def json_schema(msg_type) -> bytes:
    """A JSON Schema of a JSON bus message, from its dataclass fields."""
    hints = typing.get_type_hints(msg_type)
    props = {"v": {"type": "integer"}}
    for f in dataclasses.fields(msg_type):
        props[f.name] = {"type": _json_type(hints[f.name])}
    return json.dumps(
        {"title": f"cellbot.{msg_type.__name__}", "type": "object", "properties": props}
    ).encode()


def _json_type(hint):
    """JSON Schema type of a field: floats may be null (a NaN on the bus), `X | None` too."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return sorted({t for arg in typing.get_args(hint) for t in _as_list(_json_type(arg))})
    if hint is type(None):
        return "null"
    if hint is float:
        return ["null", "number"]
    return _JSON_TYPES.get(typing.get_origin(hint) or hint, "string")


def _as_list(value) -> list:
    return value if isinstance(value, list) else [value]


def frame_to_image(data: bytes) -> bytes:
    """A bus Frame as the JSON of a foxglove.RawImage (mono8), keeping the Frame's own header fields."""
    frame = Frame.decode(data)
    h, w = frame.pixels.shape
    return json.dumps(
        {
            "timestamp": {"sec": frame.t_ns // 1_000_000_000, "nsec": frame.t_ns % 1_000_000_000},
            "frame_id": FRAME_ID,
            "width": w,
            "height": h,
            "encoding": "mono8",
            "step": w,
            "data": base64.b64encode(frame.pixels.data).decode(),
            "t_ns": frame.t_ns,
            "seq": frame.seq,
            "roi_x": frame.roi_x,
            "roi_y": frame.roi_y,
        }
    ).encode()


def image_to_frame(data: bytes) -> bytes:
    """The bus Frame encoding of a recorded foxglove.RawImage."""
    import numpy as np

    image = json.loads(data)
    pixels = np.frombuffer(base64.b64decode(image["data"]), dtype=np.uint8).reshape(
        image["height"], image["width"]
    )
    return bytes(Frame(image["t_ns"], image["seq"], pixels, image["roi_x"], image["roi_y"]).encode())


class LogWriter:
    """Appends bus samples to an MCAP file; `flush` makes everything so far survive a SIGKILL."""

    def __init__(self, path: str | Path, *, rig_name: str, rig_file_text: str = ""):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = open(self.path, "wb")
        self._writer = Writer(self._file, use_chunking=False)
        self._writer.start(profile=LOG_PROFILE, library="cellbot")
        self._writer.add_metadata("cellbot", {"format_version": LOG_FORMAT_VERSION, "rig": rig_name})
        if rig_file_text:
            now = time.time_ns()
            self._writer.add_attachment(now, now, "rig.toml", "application/toml", rig_file_text.encode())
        self._prefix = f"cellbot/{rig_name}/"
        self._channels: dict[str, tuple[int, str]] = {}  # key -> (channel id, schema name)
        self._schemas: dict[str, int] = {}
        self.messages = 0
        self._file.flush()

    def write(self, key: str, data: bytes, log_time_ns: int) -> None:
        entry = self._channels.get(key)
        if entry is None:
            entry = self._channels[key] = self._register(key)
        channel, schema = entry
        if schema == IMAGE_SCHEMA:
            try:
                data = frame_to_image(data)
            except BusMessageError:  # not a frame after all: keep its bytes
                channel, schema = self._opaque_channel(key + "#bad"), OPAQUE_SCHEMA
        if schema == OPAQUE_SCHEMA:
            data = json.dumps({"data": base64.b64encode(data).decode()}).encode()
        self._writer.add_message(channel, log_time=log_time_ns, data=data, publish_time=log_time_ns)
        self.messages += 1

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        """Write the summary and footer (a crash skips this; the file is still readable)."""
        self._writer.finish()
        self._file.close()

    def abandon(self) -> None:
        """Close without a summary (a full disk): what was flushed reads like a crashed log."""
        try:
            self._file.close()
        except OSError:
            pass

    def _register(self, key: str) -> tuple[int, str]:
        """(channel id, schema name) of a new key."""
        msg_type = message_type_for(key[len(self._prefix) :]) if key.startswith(self._prefix) else None
        if msg_type is None:
            return self._opaque_channel(key), OPAQUE_SCHEMA
        if msg_type is Frame:
            schema = self._schema(IMAGE_SCHEMA, IMAGE_JSON_SCHEMA)
            return self._writer.register_channel(
                topic=key, message_encoding="json", schema_id=schema
            ), IMAGE_SCHEMA
        name = f"cellbot.{msg_type.__name__}"
        schema = self._schema(name, json_schema(msg_type))
        return self._writer.register_channel(topic=key, message_encoding="json", schema_id=schema), name

    def _schema(self, name: str, data: bytes) -> int:
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(name, "jsonschema", data)
        return self._schemas[name]

    def _opaque_channel(self, key: str) -> int:
        schema = self._schema(OPAQUE_SCHEMA, OPAQUE_JSON_SCHEMA)
        return self._writer.register_channel(topic=key, message_encoding="json", schema_id=schema)


def read_log(path: str | Path) -> Iterator[LogRecord]:
    """Every message of a log in file order; a file torn by a crash ends at its last whole record."""
    path = Path(path)
    try:
        stream = open(path, "rb")
    except OSError as exc:
        raise LogError(f"{path}: cannot open ({exc.strerror})") from None
    with stream:
        reader = NonSeekingReader(stream)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                yield _record(schema.name if schema is not None else "", channel.topic, message)
        except McapError as exc:
            if "magic" in str(exc).lower() or stream.tell() <= 8:
                raise LogError(
                    f"{path}: not an MCAP log ({exc}); give a file written by the recorder"
                ) from None
            return  # the torn end of a log whose writer was killed
        except struct.error:
            return


def _record(schema: str, topic: str, message) -> LogRecord:
    """A stored message as the bus sample it was (frames and opaque bytes decoded back)."""
    if schema == IMAGE_SCHEMA:
        return LogRecord(topic, message.log_time, image_to_frame(message.data), "Frame")
    if schema == OPAQUE_SCHEMA:
        return LogRecord(
            topic.removesuffix("#bad"),
            message.log_time,
            base64.b64decode(json.loads(message.data)["data"]),
            "",
        )
    return LogRecord(topic, message.log_time, message.data, schema.removeprefix("cellbot."))


def log_rig_file(path: str | Path) -> str:
    """The rig file text attached to a log ("" if none)."""
    with open(path, "rb") as stream:
        try:
            for attachment in NonSeekingReader(stream).iter_attachments():
                if attachment.name == "rig.toml":
                    return attachment.data.decode()
        except (McapError, struct.error):
            pass
    return ""


class RecorderNode(Node):
    """Subscribes to cellbot/<rig>/** and writes every sample; see the module docstring."""

    NAME = "recorder"

    def __init__(self, rig, bus, *, path: str | Path | None = None):
        super().__init__(rig, bus)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.path = Path(path) if path else Path(rig.recorder.directory) / f"{rig.name}-{stamp}.mcap"
        self._flush_s = rig.recorder.flush_ms / 1000
        rate_hz = rig.recorder.frame_rate_hz
        self._frame_period_ns = int(1e9 / rate_hz) if rate_hz > 0 else None
        self._min_free_bytes = rig.recorder.min_free_mb * 1_000_000
        self._frame_key = bus.key(Frame.TOPIC)
        self._next_frame_ns = 0
        self.log: LogWriter | None = None

    def setup(self) -> None:
        self._samples = Inbox(100_000)
        if self._enough_space(self.path.parent):
            rig_text = (
                Path(self.rig.source).read_text()
                if self.rig.source and Path(self.rig.source).is_file()
                else ""
            )
            try:
                self.log = LogWriter(self.path, rig_name=self.rig.name, rig_file_text=rig_text)
            except OSError as exc:
                self._stop_recording(
                    f"cannot write {self.path} ({exc.strerror}); set [recorder] directory to a "
                    "writable folder"
                )
        if self.log is not None:
            self.bus.subscribe_raw(self.bus.key("**"), self._on_sample)
            self.detail = str(self.path)
        self._flushed_s = time.monotonic()

    def step(self) -> None:
        first = self._samples.get(min(0.05, self._flush_s))
        if self.log is None:
            self._samples.drain()
            return
        if first is not None:
            self._write([first] + self._samples.drain())
        if self.log is not None and time.monotonic() - self._flushed_s >= self._flush_s:
            self._flush()
            self._flushed_s = time.monotonic()

    def teardown(self) -> None:
        if self.log is not None:
            self._write(self._samples.drain())
        if self.log is not None:
            self._close()

    def _on_sample(self, key: str, data: bytes) -> None:
        """On zenoh's thread: frames beyond the bounded rate are dropped here, before the queue."""
        now_ns = time.time_ns()
        if key == self._frame_key:
            if self._frame_period_ns is None or now_ns < self._next_frame_ns:
                return
            self._next_frame_ns = now_ns + self._frame_period_ns
        self._samples.put((key, data, now_ns))

    def _write(self, samples: list) -> None:
        try:
            for key, data, t_ns in samples:
                cast(LogWriter, self.log).write(key, data, t_ns)
        except OSError as exc:
            self._stop_recording(f"writing {self.path} failed ({exc.strerror})")

    def _flush(self) -> None:
        try:
            cast(LogWriter, self.log).flush()
        except OSError as exc:
            self._stop_recording(f"writing {self.path} failed ({exc.strerror})")
            return
        self._enough_space(self.path.parent)

    def _enough_space(self, directory: Path) -> bool:
        """Free space of the log's file system above recorder.min_free_mb; otherwise stop recording."""
        probe = next((p for p in (directory, *directory.parents) if p.exists()), Path("."))
        free = shutil.disk_usage(probe).free
        if free >= self._min_free_bytes:
            return True
        self._stop_recording(
            f"only {free / 1e6:.0f} MB free on {probe} (recorder.min_free_mb = "
            f"{self.rig.recorder.min_free_mb})"
        )
        return False

    def _stop_recording(self, why: str) -> None:
        """Close the log as well as the disk allows; the node (and the rig) runs on, recording nothing."""
        if self.log is not None:
            self._close()
            self.log = None
        self.warning = f"recording stopped: {why}; free disk space and restart the rig to record again"
        self.detail = "not recording"
        log.warning("%s", self.warning)

    def _close(self) -> None:
        try:
            cast(LogWriter, self.log).close()
        except OSError:  # no room for the summary: the records flushed so far still read (torn end)
            cast(LogWriter, self.log).abandon()
