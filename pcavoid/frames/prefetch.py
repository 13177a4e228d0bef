"""Run an iterator in a background thread, a few items ahead of its consumer.

Reading and decompressing a log (zstd, lz4 and numpy release the GIL) then overlaps with the
evaluation and output of the batches already read. The queue is bounded, so memory stays flat.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Generator, Iterable
from typing import TypeVar

T = TypeVar("T")

_END = object()


def prefetch(items: Iterable[T], depth: int = 3) -> Generator[T, None, None]:
    """Yield the items of ``items``, produced by a worker thread at most ``depth`` ahead.

    An exception in the worker is raised here, in the consumer, when its turn comes. When the
    consumer stops early (an error, Ctrl-C, ``break``), the worker is stopped and joined before
    this generator returns, so whatever the iterator reads from can be closed safely.
    """
    q: queue.Queue[object] = queue.Queue(maxsize=depth)
    stop = threading.Event()
    failure: list[BaseException] = []

    def work() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.05)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
        except BaseException as err:  # handed to the consumer
            failure.append(err)
        finally:
            while not stop.is_set():
                try:
                    q.put(_END, timeout=0.05)
                    break
                except queue.Full:
                    continue

    worker = threading.Thread(target=work, name="pcavoid-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            item = q.get()
            if item is _END:
                break
            yield item  # type: ignore[misc]
        if failure:
            raise failure[0]
    finally:
        stop.set()
        while worker.is_alive():
            try:
                while True:
                    q.get_nowait()
            except queue.Empty:
                pass
            worker.join(timeout=0.05)
