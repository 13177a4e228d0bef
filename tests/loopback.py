"""Servers on 127.0.0.1 that are not Dask schedulers, for ``--scheduler`` tests.

:func:`fake_scheduler` binds a free loopback port, answers every connection as ``mode`` says, in
daemon threads, and closes everything on exit. Nothing connects anywhere but loopback.
"""

from __future__ import annotations

import os
import socket
import struct
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

#: What each mode does with a connection.
MODES = {
    "silent": "accepts and never sends a byte",
    "http": "reads the request, answers an HTTP 400, then keeps the connection open",
    "banner": "sends an HTTP response at once, as a server that speaks first",
    "garbage": "sends 4 KiB of random bytes at once",
    "close": "closes the connection at once",
    "length": "sends a plausible Dask length (200 bytes), then nothing",
    "frames": "sends a plausible Dask length, then 200 bytes that are not Dask's frames",
}

_HTTP = b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\nConnection: keep-alive\r\n\r\n"


def _serve(conn: socket.socket, mode: str, stop: threading.Event) -> None:
    with conn:
        try:
            if mode == "close":
                return
            if mode == "http":
                conn.settimeout(5)
                if conn.recv(65536):
                    conn.sendall(_HTTP)
            elif mode == "banner":
                conn.sendall(_HTTP)
            elif mode == "garbage":
                data = bytearray(os.urandom(4096))
                data[7 if sys.byteorder == "little" else 0] |= 0x80  # a first length over 2**63
                conn.sendall(bytes(data))
            elif mode == "length":
                conn.sendall(struct.pack("Q", 200))
            elif mode == "frames":
                conn.sendall(struct.pack("Q", 200) + b"\xff" * 200)
            stop.wait(60)  # keep the connection open, sending nothing more
        except OSError:
            pass


@contextmanager
def fake_scheduler(mode: str) -> Iterator[str]:
    """``tcp://127.0.0.1:PORT`` of a server that behaves as :data:`MODES` ``[mode]``."""
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}")
    stop = threading.Event()
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(("127.0.0.1", 0))
    listener.listen(16)
    listener.settimeout(0.1)
    port = listener.getsockname()[1]

    def accept() -> None:
        while not stop.is_set():
            try:
                conn, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            threading.Thread(target=_serve, args=(conn, mode, stop), daemon=True).start()

    thread = threading.Thread(target=accept, name=f"fake-scheduler-{mode}", daemon=True)
    thread.start()
    try:
        yield f"tcp://127.0.0.1:{port}"
    finally:
        stop.set()
        thread.join(5)
        listener.close()
