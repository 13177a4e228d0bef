"""Builders of hostile worlds for ``pcavoid simulate``: maps and worlds files that are large, or
small and costly, written in a folder row by row or entry by entry (nothing large is held here).

Used by ``tests/sim/test_hostile_worlds.py`` and ``bench/bench_hostile_worlds.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

FREE, WALL = 254, 0


def _map_yaml(path: Path, image: str, resolution: float = 0.05) -> Path:
    path.write_text(f"image: {image}\nresolution: {resolution}\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n")
    return path


def dots_map(folder: Path, n: int, name: str = "dots") -> Path:
    """An ``n`` x ``n`` P5 map (5 cm cells) whose every other cell of every other row is an
    isolated occupied dot: 4 wall segments a dot, (n / 2)^2 dots. The start (0.07, 0.07) is free.
    10^4 x 10^4 is 100 MB on disk and makes 10^8 segments."""
    dotted = np.full(n, FREE, dtype=np.uint8)
    dotted[1::2] = WALL
    free = np.full(n, FREE, dtype=np.uint8).tobytes()
    dotted_row = dotted.tobytes()
    with (folder / f"{name}.pgm").open("wb") as f:
        f.write(f"P5\n{n} {n}\n255\n".encode())
        for j in range(n):  # row 0 is the top: the bottom row (j = n - 1) is free, as is column 0
            f.write(dotted_row if j % 2 == 0 and j != n - 1 else free)
    return _map_yaml(folder / f"{name}.yaml", f"{name}.pgm")


def walled_map(folder: Path, n: int, name: str = "walled") -> Path:
    """An ``n`` x ``n`` P5 map (5 cm cells), free within a wall one cell thick: 8 segments.
    10^4 x 10^4 is 100 MB on disk."""
    inner = np.full(n, FREE, dtype=np.uint8)
    inner[[0, -1]] = WALL
    with (folder / f"{name}.pgm").open("wb") as f:
        f.write(f"P5\n{n} {n}\n255\n".encode())
        f.write(bytes(n))
        row = inner.tobytes()
        for _ in range(n - 2):
            f.write(row)
        f.write(bytes(n))
    return _map_yaml(folder / f"{name}.yaml", f"{name}.pgm")


def plain_map(folder: Path, size_bytes: int, name: str = "plain") -> Path:
    """A square plain (P2) map of about ``size_bytes``: free cells (``254``) inside a wall, one
    value and a space or newline each (4 bytes a cell). 120 MB is 5,477 x 5,477 cells."""
    n = int((size_bytes / 4) ** 0.5)
    edge = (" ".join(["  0"] * n) + "\n").encode()
    inner = ("  0 " + " ".join(["254"] * (n - 2)) + "   0\n").encode()
    with (folder / f"{name}.pgm").open("wb") as f:
        f.write(f"P2\n# a plain map\n{n} {n}\n255\n".encode())
        f.write(edge)
        for _ in range(n - 2):
            f.write(inner)
        f.write(edge)
    return _map_yaml(folder / f"{name}.yaml", f"{name}.pgm")


def pocket_map(folder: Path, n: int = 1200, dots: int = 40_000, name: str = "pocket") -> Path:
    """An ``n`` x ``n`` map (5 cm cells) strewn with ``dots`` random isolated cells (about 4
    segments each), and a closed square room 3 m wide about (5, 5) m: a robot started there
    can never leave, and turns until the time limit, with all those obstacles around it."""
    rng = np.random.default_rng(7)
    img = np.full((n, n), FREE, dtype=np.uint8)
    at = rng.integers(0, n, (dots, 2))
    img[at[:, 0], at[:, 1]] = WALL
    lo, hi = 70, 130  # cells 70..129 (3.5-6.5 m), row 0 at the top
    rows = slice(n - hi, n - lo)
    img[rows, lo:hi] = FREE
    img[n - hi, lo:hi] = img[n - lo - 1, lo:hi] = WALL
    img[rows, lo] = img[rows, hi - 1] = WALL
    (folder / f"{name}.pgm").write_bytes(f"P5\n{n} {n}\n255\n".encode() + img.tobytes())
    return _map_yaml(folder / f"{name}.yaml", f"{name}.pgm")


def _world(index: int, cylinders: int, rng: np.random.Generator) -> dict[str, object]:
    xy = np.round(rng.uniform([-4.4, 5.0], [-0.1, 9.2], (cylinders, 2)), 4)
    return {
        "index": index,
        "radius": 0.075,
        "cylinders": xy.tolist(),
        "start": [-2.25, 3.0, 1.5707963],
        "goal": [-2.25, 13.0],
    }


def big_worlds_file(folder: Path, size_bytes: int, name: str = "big.json") -> Path:
    """A worlds file in BARN's form of about ``size_bytes``: worlds of 20,000 cylinders each."""
    rng = np.random.default_rng(3)
    entry = json.dumps(_world(0, 20_000, rng))[len('{"index": 0') :]  # one world's text, reused
    path = folder / name
    with path.open("w") as f:
        f.write("{")
        written, k = 1, 0
        while written < size_bytes:
            text = ("," if k else "") + f'"w{k}": {{"index": {k}' + entry
            f.write(text)
            written += len(text)
            k += 1
        f.write("}")
    return path


def many_worlds_file(folder: Path, size_bytes: int, name: str = "many.json") -> Path:
    """A worlds file of about ``size_bytes`` (just under the limit) of tiny worlds (no cylinders):
    a file that is small for its cost, about 80 bytes a world."""
    path = folder / name
    with path.open("w") as f:
        f.write("{")
        written, k = 1, 0
        while True:
            text = ("," if k else "") + (
                f'"{k}":{{"index":{k},"radius":1,"cylinders":[],"start":[0,0,0],"goal":[9,9]}}'
            )
            if written + len(text) + 1 > size_bytes:
                break
            f.write(text)
            written += len(text)
            k += 1
        f.write("}")
    return path


def crowded_worlds_file(folder: Path, size_bytes: int, name: str = "crowded.json") -> Path:
    """One world of about ``size_bytes`` of cylinders at (0, 0), 6 bytes each: 16 MiB is 2.8
    million of them."""
    n = (size_bytes - 120) // 6
    path = folder / name
    with path.open("w") as f:
        f.write('{"w": {"index": 1, "radius": 0.1, "start": [0, 0, 0], "goal": [5, 5], "cylinders": [')
        f.write(",".join(["[0,0]"] * n))
        f.write("]}}")
    return path


def index_worlds_file(folder: Path, index: int, name: str = "index.json") -> Path:
    """One world of BARN's form whose index is ``index``."""
    path = folder / name
    path.write_text(json.dumps({"huge": _world(index, 10, np.random.default_rng(0))}))
    return path
