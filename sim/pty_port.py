"""A pseudo-terminal that stands in for the coil driver's USB serial port.

The host's unchanged link opens `path` with pyserial as if it were the real
board. This end keeps the slave side open too, so a host that closes and reopens
the port never hangs the simulator up. Bytes nobody reads pile up in the kernel
buffer, then in a small queue here; when that is full, whole sends (frames) are
dropped, as the reference firmware drops whole frames when its TX queue is full,
so a host that starts reading again never sees half a frame.
"""

from __future__ import annotations

import errno
import os
import select
import tty


class PtyPort:
    """Raw, non-blocking pty; `receive` and `send` move bytes on the driver's side."""

    def __init__(self, max_pending_bytes: int = 4096):
        self.max_pending_bytes = max_pending_bytes
        self._pending = bytearray()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line editing, no newline translation
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self.dropped_bytes = 0

    def receive(self, timeout_s: float) -> bytes:
        """Bytes the host wrote, waiting at most `timeout_s` for the first one."""
        ready, _, _ = select.select([self._master], [], [], max(0.0, timeout_s))
        if not ready:
            return b""
        chunks = []
        while True:
            try:
                chunk = os.read(self._master, 4096)
            except BlockingIOError:
                break
            except OSError as exc:
                if exc.errno == errno.EIO:  # no host side attached right now
                    break
                raise
            if not chunk:
                break
            chunks.append(chunk)
        return b"".join(chunks)

    @property
    def pending_bytes(self) -> int:
        """Bytes queued here that the pty has not taken yet."""
        return len(self._pending)

    def send(self, data: bytes) -> None:
        """Queue `data` whole (or drop it whole when the queue is full) and write what the pty takes.

        Call it with b"" to keep flushing while the host is slow to read.
        """
        if len(self._pending) + len(data) > self.max_pending_bytes:
            self.dropped_bytes += len(data)
        else:
            self._pending += data
        while self._pending:
            try:
                written = os.write(self._master, self._pending)
            except BlockingIOError:
                return
            del self._pending[:written]

    def close(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self._master = self._slave = -1

    def __enter__(self) -> PtyPort:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
