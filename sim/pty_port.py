"""A pseudo-terminal that stands in for the coil driver's USB serial port.

The host's unchanged link opens `path` with pyserial as if it were the real
board. This end keeps the slave side open too, so a host that closes and reopens
the port never hangs the simulator up. Bytes nobody reads pile up in the kernel
buffer until it is full; after that they are dropped, as a UART with no listener
would lose them.
"""

from __future__ import annotations

import errno
import os
import select
import tty


class PtyPort:
    """Raw, non-blocking pty; `receive` and `send` move bytes on the driver's side."""

    def __init__(self):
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

    def send(self, data: bytes) -> None:
        """Queue bytes for the host; what does not fit in the kernel buffer is dropped."""
        view = memoryview(data)
        while view:
            try:
                written = os.write(self._master, view)
            except BlockingIOError:
                self.dropped_bytes += len(view)
                return
            view = view[written:]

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
