"""Checksums of run files, and the check that a file is a whole, unaltered run.

A run file stores, beside its metadata, the SHA-256 of its contents
(:func:`run_digest`): every column's name, type, null mask and values, then the
metadata JSON. The digest is taken from the values as NumPy sees them (strings as
JSON), not from Parquet's or Arrow's byte layout, so it does not depend on how the
file was chunked, compressed or which pyarrow wrote it. :func:`check_run_file`
reads a file and raises :class:`CorruptRunError` naming what is wrong.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mpcbench.errors import MpcbenchError, one_line

#: schema metadata key of the run's configuration, metrics and provenance (JSON)
META_KEY = b"mpcbench"
#: schema metadata key of the run's checksum (hex SHA-256 of :func:`run_digest`)
CHECKSUM_KEY = b"mpcbench.sha256"


class CorruptRunError(MpcbenchError):
    """A run file that is truncated, unreadable, foreign or altered since it was written."""


def _column_bytes(column: pa.ChunkedArray) -> bytes:
    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    values = array.to_numpy(zero_copy_only=False)
    if values.dtype.kind in "biufcmM":
        data = np.ascontiguousarray(values).tobytes()
    else:
        data = json.dumps(array.to_pylist(), default=str).encode()
    if array.null_count:
        data += np.asarray(array.is_null().to_numpy(zero_copy_only=False)).tobytes()
    return data


def run_digest(table: pa.Table, meta: bytes) -> str:
    """Hex SHA-256 of a run's columns (name, type, nulls, values) and its metadata JSON."""
    digest = hashlib.sha256()
    for name, column in zip(table.column_names, table.columns, strict=True):
        for part in (name.encode(), str(column.type).encode(), _column_bytes(column)):
            digest.update(len(part).to_bytes(8, "little"))
            digest.update(part)
    digest.update(meta)
    return digest.hexdigest()


def with_checksum(table: pa.Table, meta: bytes) -> pa.Table:
    """``table`` with ``meta`` and its checksum in the schema metadata."""
    md = dict(table.schema.metadata or {})
    md[META_KEY] = meta
    md[CHECKSUM_KEY] = run_digest(table, meta).encode()
    return table.replace_schema_metadata(md)


def check_run_file(path: str | Path) -> dict[str, Any]:
    """The run metadata of ``path`` once its checksum matches; else :class:`CorruptRunError`."""
    try:
        table = pq.read_table(path)
    except Exception as exc:  # noqa: BLE001 - whatever the reader says, it is not a run
        raise CorruptRunError(f"not a readable Parquet file ({type(exc).__name__}: "
                              f"{one_line(exc)})") from None
    md = table.schema.metadata or {}
    if META_KEY not in md:
        raise CorruptRunError("no mpcbench metadata: not a run file")
    if CHECKSUM_KEY not in md:
        raise CorruptRunError("no checksum: not written by this mpcbench")
    try:
        meta = json.loads(md[META_KEY])
    except ValueError:
        raise CorruptRunError("its metadata is not valid JSON") from None
    if not isinstance(meta, dict):
        raise CorruptRunError("its metadata is not a JSON object")
    if run_digest(table, md[META_KEY]) != md[CHECKSUM_KEY].decode(errors="replace"):
        raise CorruptRunError("checksum mismatch: the file changed after it was written")
    return meta
