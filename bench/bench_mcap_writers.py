"""pcavoid's chunk writer against the ``mcap`` library's ``Writer``, on the same messages.

    python bench/bench_mcap_writers.py [--frames 5000] [--repeats 5]

Two inputs: the ``decisions.mcap`` of ``pcavoid replay LOG --kernel greedy --kernel gaussian``
on the benchmark log (``bench_replay.make_log``: 720-beam scans, ``--frames`` of them), and a
simulated run's log (a laser and a sonar run of 754 steps in an empty world, written by
:class:`pcavoid.studies.run_log.RunLog`). Every message of each file is read back (already
serialized) and written again, interleaved and repeated, by

- ``mcap.writer.Writer`` (zstd, its default 1 MiB chunks), message by message, and
- :class:`pcavoid.outputs.foxglove.chunks.ChunkedMcap` through :class:`MessageChunks`, the
  path the run logs and ``--with-source`` take (zstd -2, 4 MiB chunks, a worker thread).

It prints the median times (and ranges) and the files' sizes. The replay's own path (a chunk
per batch, built in numpy) is faster still; ``bench/bench_outputs.py`` times the whole command.
Not a unit test.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_outputs import pcavoid_command
from bench_replay import make_log

Messages = list[tuple[Any, Any, Any]]  # (schema, channel, message) records of mcap's reader


def read_all(path: Path) -> Messages:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        return list(make_reader(f).iter_messages(log_time_order=False))


def rewrite(messages: Messages, target: Any) -> None:
    """``messages`` through ``target``'s ``register_schema``, ``register_channel``, ``add_message``
    (``mcap.writer.Writer``'s, which :class:`MessageChunks` has too)."""
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    for schema, channel, message in messages:
        if channel.id not in channels:
            if schema.id not in schemas:
                schemas[schema.id] = target.register_schema(schema.name, schema.encoding, schema.data)
            channels[channel.id] = target.register_channel(
                channel.topic, channel.message_encoding, schemas[schema.id]
            )
        target.add_message(
            channels[channel.id], message.log_time, message.data, message.publish_time, message.sequence
        )


def with_library(messages: Messages) -> int:
    from mcap.writer import CompressionType, Writer

    out = io.BytesIO()
    writer = Writer(out, compression=CompressionType.ZSTD)
    writer.start(profile="", library="bench")
    rewrite(messages, writer)
    writer.finish()  # type: ignore[no-untyped-call]
    return len(out.getvalue())


def with_chunks(messages: Messages) -> int:
    from pcavoid.outputs.foxglove.chunks import ChunkedMcap, MessageChunks

    out = io.BytesIO()
    mcap = ChunkedMcap(out, "bench")
    target = MessageChunks(mcap)
    rewrite(messages, target)
    target.flush()
    mcap.finish()
    return len(out.getvalue())


WRITERS: dict[str, Callable[[Messages], int]] = {"mcap Writer": with_library, "pcavoid chunks": with_chunks}


def compare(name: str, messages: Messages, repeats: int) -> None:
    times: dict[str, list[float]] = {w: [] for w in WRITERS}
    sizes: dict[str, int] = {}
    for _ in range(repeats):
        for w, write in WRITERS.items():
            t = time.perf_counter()
            sizes[w] = write(messages)
            times[w].append(time.perf_counter() - t)
    print(f"{name}: {len(messages)} messages, median of {repeats}:")
    for w, ts in times.items():
        print(
            f"  {w:15s} {statistics.median(ts) * 1000:8.1f} ms"
            f"  (range {min(ts) * 1000:.1f} to {max(ts) * 1000:.1f})  {sizes[w] / 1e6:.2f} MB"
        )
    ratio = [a / b for a, b in zip(times["mcap Writer"], times["pcavoid chunks"], strict=True)]
    print(f"  mcap Writer / pcavoid chunks: {statistics.median(ratio):.2f} (median of the rounds' ratios)")


def run_logs(folder: Path) -> list[Path]:
    import numpy as np

    from pcavoid.core import Config, Settings, parse_kernel
    from pcavoid.sim.loop import SimSettings, simulate_world
    from pcavoid.sim.sensors import Laser, Noise, SonarRing
    from pcavoid.sim.world import generate_world
    from pcavoid.studies.run_log import RunLog

    world = generate_world(1, fill=0.0)
    empty = dataclasses.replace(
        world.obstacles, centers=np.zeros((0, 2)), radii=np.zeros(0), segments=np.zeros((0, 2, 2))
    )
    world = dataclasses.replace(world, obstacles=empty, goal=(world.start[0] + 150.0, world.start[1]))
    cfg = Config(parse_kernel("gaussian"), alpha=1.0, beta=1.0)
    paths = []
    for name, sensor in (("laser", Laser()), ("sonar", SonarRing(16))):
        sim = SimSettings(sensor=sensor, noise=Noise(sigma=0.01, dropout=0.02), time_limit=100.0)
        path = folder / f"run_{name}.mcap"
        with RunLog(path, world, sensor, cfg) as log:
            (result,) = simulate_world(world, [cfg], [4], Settings(), sim, recorder=log)
            log.close(result)
        paths.append(path)
    return paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=5_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    log = make_log(args.frames, 720)
    with tempfile.TemporaryDirectory() as tmp:
        decisions = Path(tmp) / "d.mcap"
        command = [*pcavoid_command(), "replay", str(log), "--kernel", "greedy", "--kernel", "gaussian"]
        subprocess.run([*command, "-o", str(decisions)], check=True, capture_output=True)
        compare(f"decisions.mcap of {log.name}", read_all(decisions), args.repeats)
        for path in run_logs(Path(tmp)):
            compare(f"{path.stem} ({path.stat().st_size / 1e6:.2f} MB)", read_all(path), args.repeats)


if __name__ == "__main__":
    main()
