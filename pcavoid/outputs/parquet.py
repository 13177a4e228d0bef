"""Parquet output: the decision table of a replay, and the results tables of sweep and simulate.

The decision file holds the rows of the CSV decision table (:mod:`pcavoid.outputs.decision_table`) with
typed columns: int64 times and frame, int32 configuration and sector, float64 values, and
dictionary-encoded ``topic``, ``kernel`` and ``status``; zstd compressed. Where the CSV leaves a
cell empty (no sector: every value; a margin that is NaN) the Parquet value is null. Values are
kept at full precision (the CSV rounds them to six significant digits, headings to 0.001 deg);
text is kept as it is (the CSV neutralises a formula start, as JSON Lines does not).

Rows are streamed in row groups of about :data:`ROW_GROUP_ROWS` through
``pyarrow.parquet.ParquetWriter``, so memory stays flat; the file is written beside the target
under a hidden temporary name and renamed over it only on success.

pyarrow is imported here only, when a Parquet file is written (a CSV replay never loads it).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, Final

import numpy as np
from numpy.typing import NDArray

from pcavoid.core.engine import BatchResult, Config
from pcavoid.outputs.files import _named, atomic_binary

if TYPE_CHECKING:
    from pcavoid.outputs.contract import SinkContext

#: Rows gathered before one row group is written (batches are joined up to at least this many).
ROW_GROUP_ROWS: Final = 65_536
COMPRESSION: Final = "zstd"

#: The decision columns and their types (:data:`pcavoid.outputs.decision_table.COLUMNS`, in order).
DECISION_TYPES: Final = (
    ("time_ns", "int64"),
    ("stamp_ns", "int64"),
    ("frame", "int64"),
    ("topic", "dictionary"),
    ("config", "int32"),
    ("kernel", "dictionary"),
    ("alpha", "float64"),
    ("beta", "float64"),
    ("sector_width_deg", "float64"),
    ("sector", "int32"),
    ("heading_deg", "float64"),
    ("q_max", "float64"),
    ("margin", "float64"),
    ("range_m", "float64"),
    ("status", "dictionary"),
)


def _arrow_type(kind: str) -> Any:
    import pyarrow as pa  # type: ignore[import-untyped, unused-ignore]

    if kind == "dictionary":
        return pa.dictionary(pa.int32(), pa.string())
    return {
        "int64": pa.int64(),
        "int32": pa.int32(),
        "float64": pa.float64(),
        "string": pa.string(),
        "bool": pa.bool_(),
    }[kind]


def schema(types: Sequence[tuple[str, str]]) -> Any:
    """The ``pyarrow.Schema`` of ``(name, kind)`` columns (kinds as in :data:`DECISION_TYPES`)."""
    import pyarrow as pa  # type: ignore[import-untyped, unused-ignore]

    return pa.schema([pa.field(name, _arrow_type(kind)) for name, kind in types])


# Arrays are made from their buffers, not with ``pyarrow.array``: its first call imports pandas
# where pandas is installed (to check whether it was handed a pandas object), which took 0.3 to
# 0.4 s, longer than writing a 50,000-frame replay's table.


def _numbers(values: NDArray[Any], kind: str, valid: NDArray[np.bool_] | None = None) -> Any:
    """A numeric ``pyarrow`` array of ``values`` (cast to ``kind``), null where not ``valid``."""
    import pyarrow as pa  # type: ignore[import-untyped, unused-ignore]

    data = np.ascontiguousarray(values, dtype=np.dtype(kind))
    if valid is None or bool(valid.all()):
        return pa.Array.from_buffers(_arrow_type(kind), len(data), [None, pa.py_buffer(data)], null_count=0)
    bits = np.packbits(np.asarray(valid, np.bool_), bitorder="little")
    nulls = int(len(data) - np.count_nonzero(valid))
    return pa.Array.from_buffers(
        _arrow_type(kind), len(data), [pa.py_buffer(bits), pa.py_buffer(data)], null_count=nulls
    )


def _strings(words: Sequence[str]) -> Any:
    """A ``pyarrow`` string array of ``words`` (no nulls)."""
    import pyarrow as pa  # type: ignore[import-untyped, unused-ignore]

    encoded = [w.encode() for w in words]
    offsets = np.zeros(len(encoded) + 1, np.int32)
    np.cumsum([len(w) for w in encoded], out=offsets[1:])
    return pa.Array.from_buffers(
        pa.string(),
        len(encoded),
        [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(encoded))],
        null_count=0,
    )


def _dictionary(indices: NDArray[Any], values: Any) -> Any:
    """A dictionary array (int32 indices into the string array ``values``; no nulls)."""
    import pyarrow as pa  # type: ignore[import-untyped, unused-ignore]

    data = np.ascontiguousarray(indices, dtype=np.int32)
    return pa.DictionaryArray.from_buffers(
        _arrow_type("dictionary"), len(data), [None, pa.py_buffer(data)], values, null_count=0
    )


class DecisionColumns:
    """Turns each :class:`BatchResult` into the decision table's rows as one
    ``pyarrow.RecordBatch`` of :data:`DECISION_TYPES` (the Parquet file's rows; the Python API's
    :meth:`pcavoid.api.Decisions.to_arrow`)."""

    def __init__(self, configs: Sequence[Config]) -> None:
        self.configs = list(configs)
        self.schema = schema(DECISION_TYPES)
        labels = [c.kernel.label for c in self.configs]
        names = list(dict.fromkeys(labels))
        self._kernels = _strings(names)
        self._kernel_index = np.array([names.index(x) for x in labels], dtype=np.int32)
        self._alpha = np.array([c.alpha for c in self.configs], dtype=np.float64)
        self._beta = np.array([c.beta for c in self.configs], dtype=np.float64)
        self._width = np.array([c.sector_width_deg for c in self.configs], dtype=np.float64)
        self._status = _strings(["ok", "blocked"])

    def record_batch(self, result: BatchResult) -> Any:
        """The rows of one batch, frame-major as the CSV: row ``f * C + c`` is frame ``f`` under
        configuration ``c``."""
        import pyarrow as pa  # type: ignore[import-untyped, unused-ignore]

        b = result.batch
        n_cfg = len(self.configs)
        frames = len(b)
        none = (result.sector < 0).T.ravel()
        some = ~none

        def per_row(values: NDArray[Any]) -> NDArray[Any]:
            return np.ascontiguousarray(values.T).ravel()

        def floats(values: NDArray[Any], valid: NDArray[np.bool_] | None = None) -> Any:
            return _numbers(per_row(values), "float64", some if valid is None else valid)

        def repeated(values: NDArray[Any], kind: str) -> Any:
            return _numbers(np.repeat(values, n_cfg), kind)

        margin = per_row(result.margin)
        n = frames * n_cfg
        columns = [
            repeated(b.time_ns, "int64"),
            repeated(b.stamp_ns, "int64"),
            repeated(b.frame, "int64"),
            _dictionary(np.zeros(n, dtype=np.int32), _strings([b.topic])),
            _numbers(np.tile(np.arange(n_cfg, dtype=np.int32), frames), "int32"),
            _dictionary(np.tile(self._kernel_index, frames), self._kernels),
            _numbers(np.tile(self._alpha, frames), "float64"),
            _numbers(np.tile(self._beta, frames), "float64"),
            _numbers(np.tile(self._width, frames), "float64"),
            _numbers(per_row(result.sector), "int32", some),
            floats(np.degrees(result.heading)),
            floats(result.q_max),
            _numbers(margin, "float64", some & ~np.isnan(margin)),
            floats(result.r_chosen),
            _dictionary(per_row(result.blocked).astype(np.int32), self._status),
        ]
        return pa.RecordBatch.from_arrays(columns, schema=self.schema)

    def table(self, batches: Sequence[Any]) -> Any:
        """One ``pyarrow.Table`` of record batches (an empty table of the schema for none)."""
        import pyarrow as pa  # type: ignore[import-untyped, unused-ignore]

        return pa.Table.from_batches(list(batches), schema=self.schema)


class ParquetDecisionWriter:
    """A replay sink writing the decision table to an open binary file, row group by row group.

    Each row group is encoded, compressed and written by a worker thread (pyarrow releases the
    GIL) while the replay gathers the next one: one row group is written while the next is
    gathered, so memory stays flat. Call :meth:`close` when the replay is done (it writes the
    last row group and the footer).
    """

    def __init__(
        self, stream: BinaryIO, target: Path, configs: Sequence[Config], row_group_rows: int = ROW_GROUP_ROWS
    ) -> None:
        import pyarrow.parquet as pq  # type: ignore[import-untyped, unused-ignore]

        self.rows = 0
        self.target = target
        self.row_group_rows = max(1, row_group_rows)
        self.columns = DecisionColumns(configs)
        self.schema = self.columns.schema
        self._pending: list[Any] = []
        self._pending_rows = 0
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="parquet-row-groups")
        self._writing: Future[None] | None = None
        try:
            self._writer = pq.ParquetWriter(
                stream, self.schema, compression=COMPRESSION, use_dictionary=["topic", "kernel", "status"]
            )
        except OSError as err:
            raise _named(err, target) from err

    def write(self, result: BatchResult) -> None:
        n = len(result.batch) * len(self.columns.configs)
        if n == 0:
            return
        self._pending.append(self.columns.record_batch(result))
        self._pending_rows += n
        self.rows += n
        if self._pending_rows >= self.row_group_rows:
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        table = self.columns.table(self._pending)
        self._pending = []
        self._pending_rows = 0
        self._wait()
        self._writing = self._pool.submit(
            self._writer.write_table, table, row_group_size=max(table.num_rows, 1)
        )

    def _wait(self) -> None:
        """Until the row group being written is written (its error raised here)."""
        writing, self._writing = self._writing, None
        if writing is not None:
            try:
                writing.result()
            except OSError as err:
                raise _named(err, self.target) from err

    def close(self) -> None:
        """Write what is left and the file's footer."""
        self._flush()
        self._wait()
        self._pool.shutdown()
        try:
            self._writer.close()
        except OSError as err:
            raise _named(err, self.target) from err

    def abandon(self) -> None:
        """Stop without finishing (the file is being removed): close quietly."""
        self._pending = []
        self._pool.shutdown(wait=True, cancel_futures=True)
        with contextlib.suppress(Exception):
            self._writer.close()


@contextlib.contextmanager
def open_decisions(path: Path, context: SinkContext) -> Iterator[ParquetDecisionWriter]:
    """The ``.parquet`` replay sink (:func:`pcavoid.outputs.registry.register_sink`): atomic, streamed."""
    with atomic_binary(path) as stream:
        sink = ParquetDecisionWriter(stream, path, context.run.configs)
        try:
            yield sink
        except BaseException:
            sink.abandon()
            raise
        sink.close()


def write_rows(path: Path, types: Sequence[tuple[str, str]], rows: Sequence[Mapping[str, object]]) -> Path:
    """A small table (sweep results, simulate runs) as one Parquet file of typed ``(name, kind)``
    columns (:func:`rows_table`). Written as it is: the command's folder is already a temporary
    one (:func:`pcavoid.outputs.files.atomic_folder`)."""
    import pyarrow.parquet as pq  # type: ignore[import-untyped, unused-ignore]

    pq.write_table(rows_table(types, rows), path, compression=COMPRESSION)
    return path


def rows_table(types: Sequence[tuple[str, str]], rows: Sequence[Mapping[str, object]]) -> Any:
    """Rows as a ``pyarrow.Table`` of typed ``(name, kind)`` columns; ``None`` and NaN are null
    (an empty CSV cell)."""
    import pyarrow as pa  # type: ignore[import-untyped, unused-ignore]

    arrays = []
    for name, kind in types:
        values = [row[name] for row in rows]
        if kind == "dictionary":
            arrays.append(pa.array(values, pa.string()).dictionary_encode())
        elif kind == "float64":
            cells = [None if v is None or (isinstance(v, float) and math.isnan(v)) else v for v in values]
            arrays.append(pa.array(cells, pa.float64()))
        else:
            arrays.append(pa.array(values, _arrow_type(kind)))
    return pa.Table.from_arrays(arrays, schema=schema(types))
