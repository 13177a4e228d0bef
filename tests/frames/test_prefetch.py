from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

from pcavoid.errors import LogError
from pcavoid.frames.prefetch import prefetch


def test_items_arrive_in_order() -> None:
    assert list(prefetch(range(1000), depth=2)) == list(range(1000))


def test_a_worker_error_reaches_the_consumer_after_the_items_before_it() -> None:
    def items() -> Iterator[int]:
        yield 1
        yield 2
        raise LogError("x.mcap: broken")

    got: list[int] = []
    with pytest.raises(LogError, match=r"x\.mcap: broken"):
        got.extend(prefetch(items()))
    assert got == [1, 2]


def test_stopping_early_stops_the_worker() -> None:
    produced = []

    def items() -> Iterator[int]:
        for i in range(10_000):
            produced.append(i)
            yield i

    before = threading.active_count()
    gen = prefetch(items(), depth=2)
    assert next(gen) == 0
    gen.close()
    time.sleep(0.05)
    assert threading.active_count() == before
    assert len(produced) < 10
