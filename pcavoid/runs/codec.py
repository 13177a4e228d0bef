"""A finished task's result as data only, and back, in the ``pcavoid-task-result`` format
(:mod:`pcavoid.runs.data_format`: ``result.json`` and ``.npy`` arrays in an ``.npz``).

The runner knows no job's result type: each job hands it a :class:`ResultCodec`, a small record
of the result's type name, its class, and the pair that writes it as JSON values and arrays and
reads it back (a sweep's log: :func:`pcavoid.jobs.log_result.log_codec`; a study's world:
:func:`pcavoid.studies.world_runs.world_codec`). So nothing here imports a job, and a new job
brings its own codec. Decoding builds each result with its own constructor from values whose
types, dtypes and shapes the codec checks first; a file names no code and none is run. The
encoder and the decoder are a plain pair (bytes out, bytes in), for the store of ``--resume``
(:class:`pcavoid.runs.store.TaskStore`) and for results that come back from workers.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from pcavoid.runs.data_format import Archive, OtherStampError, ResultError, text_of, write_archive

__all__ = ["OtherStampError", "ResultCodec", "ResultError", "decode_result", "encode_result"]

R = TypeVar("R")


@dataclass(frozen=True)
class ResultCodec(Generic[R]):
    """How one job's task result is kept as data: ``kind`` names it in the file, ``type`` is
    its class; ``write(result, arrays)`` gives its ``result.json`` body (strings, counts,
    scalars) and puts its arrays into ``arrays`` (name -> array); ``read(archive)`` builds it
    back from an :class:`~pcavoid.runs.data_format.Archive`, checking every value it takes
    (and the sizes the job expects: a codec is made per plan), raising :class:`ResultError`."""

    kind: str
    type: type[R]
    write: Callable[[R, dict[str, np.ndarray]], dict[str, object]]
    read: Callable[[Archive], R]


def encode_result(result: R, codec: ResultCodec[R], stamp: Mapping[str, str] | None = None) -> bytes:
    """``result`` as the bytes of a ``pcavoid-task-result`` file; ``stamp`` (e.g. the plan's
    fingerprint and the task's key) is saved with it, for :func:`decode_result` to check."""
    if not isinstance(result, codec.type):
        raise TypeError(f"not a {codec.kind} result: a {type(result).__name__}")
    arrays: dict[str, np.ndarray] = {}
    return write_archive(codec.kind, stamp or {}, codec.write(result, arrays), arrays)


def decode_result(data: bytes, codec: ResultCodec[R], stamp: Mapping[str, str] | None = None) -> R:
    """The result ``data`` holds, read by ``codec``. ``stamp``: the values its stamp must have
    (a differing one is :class:`OtherStampError`).

    Raises:
        ResultError: ``data`` is not a valid result of that kind, stamp and sizes.
    """
    try:
        archive = Archive(data)
        try:
            archive.check_stamp(stamp or {})
            if archive.kind != codec.kind:
                raise ResultError(f"a {text_of(archive.kind)} result, not a {codec.kind} one")
            result = codec.read(archive)
            archive.check_all_read()
            return result
        finally:
            archive.close()
    except ResultError:
        raise
    except (MemoryError, RecursionError) as err:
        raise ResultError(f"not a pcavoid task result ({type(err).__name__})") from None
    except Exception as err:  # whatever a damaged zip or JSON raises, as one line
        from pcavoid.runs.task import task_error

        raise ResultError(f"not a pcavoid task result ({task_error(err)})") from None
