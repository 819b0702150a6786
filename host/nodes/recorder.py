"""The recorder node and the log format: every topic of the rig into one MCAP file.

Format choices (docs: read any log with `cellbot replay --list FILE`, or Foxglove):
- One channel per bus key (`cellbot/<rig>/<topic>`). JSON messages keep their
  bytes as published, with message encoding "json" and a JSON Schema built from
  the message dataclass. Camera frames keep their binary encoding (header + raw
  pixels, see cellbot.bus.messages.Frame) under the schema "cellbot.Frame" with
  encoding "cellbot-frame"; `recorder.frame_every` keeps every n-th frame only.
  Keys of no known type are kept as opaque bytes.
- Crash safety: the file is written unchunked and flushed to the OS every
  `recorder.flush_ms`, so a SIGKILL of the recorder loses at most that much.
  A killed recorder leaves no summary or footer; `read_log` reads records in
  order and stops cleanly at the torn end, so such a file replays like any other.
- The rig file the run used is attached as "rig.toml"; log_time is wall-clock
  nanoseconds at receipt (publish_time the same), the message's own t_ns is in it.
"""

from __future__ import annotations

import dataclasses
import json
import struct
import time
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Iterator

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.writer import Writer

from ..bus.messages import ALL_TYPES, Frame, NodeHeartbeat
from ..bus.zenoh_bus import Inbox
from .base import Node

LOG_PROFILE = "cellbot"
LOG_FORMAT_VERSION = "1"
FRAME_SCHEMA = "cellbot.Frame"
FRAME_ENCODING = "cellbot-frame"
FRAME_LAYOUT = (b"little-endian header struct '<4sHqQIIII': magic 'CBFR', schema version u16, t_ns i64, seq u64, "
                b"width u32, height u32, roi_x u32, roi_y u32; then width*height uint8 pixels, row-major")  # fmt: skip
_JSON_TYPES = {bool: "boolean", int: "integer", float: "number", str: "string", dict: "object", list: "array"}


class LogError(ValueError):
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
        props[f.name] = {"type": _JSON_TYPES.get(typing.get_origin(hints[f.name]) or hints[f.name], "string")}
    return json.dumps({"title": msg_type.__name__, "type": "object", "properties": props}).encode()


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
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.messages = 0
        self._file.flush()

    def write(self, key: str, data: bytes, log_time_ns: int) -> None:
        channel = self._channels.get(key)
        if channel is None:
            channel = self._channels[key] = self._register(key)
        self._writer.add_message(channel, log_time=log_time_ns, data=data, publish_time=log_time_ns)
        self.messages += 1

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        """Write the summary and footer (a crash skips this; the file is still readable)."""
        self._writer.finish()
        self._file.close()

    def _register(self, key: str) -> int:
        msg_type = message_type_for(key[len(self._prefix) :]) if key.startswith(self._prefix) else None
        if msg_type is None:
            return self._writer.register_channel(topic=key, message_encoding="application/octet-stream", schema_id=0)
        name = msg_type.__name__
        if name not in self._schemas:
            if msg_type is Frame:
                self._schemas[name] = self._writer.register_schema(FRAME_SCHEMA, FRAME_ENCODING, FRAME_LAYOUT)
            else:
                self._schemas[name] = self._writer.register_schema(f"cellbot.{name}", "jsonschema",
                                                                   json_schema(msg_type))  # fmt: skip
        encoding = FRAME_ENCODING if msg_type is Frame else "json"
        return self._writer.register_channel(topic=key, message_encoding=encoding, schema_id=self._schemas[name])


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
                name = schema.name.removeprefix("cellbot.") if schema is not None else ""
                yield LogRecord(channel.topic, message.log_time, message.data, name)
        except McapError as exc:
            if "magic" in str(exc).lower() or stream.tell() <= 8:
                raise LogError(f"{path}: not an MCAP log ({exc}); give a file written by the recorder") from None
            return  # the torn end of a log whose writer was killed
        except struct.error:
            return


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
        self._frame_every = rig.recorder.frame_every
        self._frame_key = bus.key(Frame.TOPIC)
        self._frames_seen = 0

    def setup(self) -> None:
        rig_text = Path(self.rig.source).read_text() if self.rig.source and Path(self.rig.source).is_file() else ""
        self.log = LogWriter(self.path, rig_name=self.rig.name, rig_file_text=rig_text)
        self._samples = Inbox(100_000)
        self.bus.subscribe_raw(self.bus.key("**"), lambda key, data: self._samples.put((key, data, time.time_ns())))
        self._flushed_s = time.monotonic()
        self.detail = str(self.path)

    def step(self) -> None:
        first = self._samples.get(min(0.05, self._flush_s))
        if first is not None:
            self._write([first] + self._samples.drain())
        if time.monotonic() - self._flushed_s >= self._flush_s:
            self.log.flush()
            self._flushed_s = time.monotonic()

    def teardown(self) -> None:
        self._write(self._samples.drain())
        self.log.close()

    def _write(self, samples: list) -> None:
        for key, data, t_ns in samples:
            if key != self._frame_key or self._keep_frame():
                self.log.write(key, data, t_ns)

    def _keep_frame(self) -> bool:
        self._frames_seen += 1
        return self._frame_every > 0 and (self._frames_seen - 1) % self._frame_every == 0
