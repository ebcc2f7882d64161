"""Results store: one Parquet file per finished run, written atomically.

Layout of a results folder::

    runs/<run_id>.parquet   step trace; the run's configuration and summary metrics
                            are stored in the file's schema metadata
    summary.parquet         one row per finished run (rebuilt from the run files)

A run file appears only complete (temporary file + ``os.replace``), so a study
killed at any moment leaves finished runs intact, and re-running it skips them.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

META_KEY = b"mpcbench"


class ResultsStore:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.runs_dir = self.root / "runs"
        self.runs_dir.mkdir(parents=True, exist_ok=True)

    def path(self, run_id: str) -> Path:
        return self.runs_dir / f"{run_id}.parquet"

    def has(self, run_id: str) -> bool:
        return self.path(run_id).exists()

    def write(self, run_id: str, trace: pd.DataFrame, meta: dict[str, Any]) -> Path:
        table = pa.Table.from_pandas(trace, preserve_index=False)
        md = dict(table.schema.metadata or {})
        md[META_KEY] = json.dumps(meta, default=_json_default).encode()
        table = table.replace_schema_metadata(md)
        fd, tmp = tempfile.mkstemp(dir=self.runs_dir, suffix=".tmp")
        os.close(fd)
        try:
            pq.write_table(table, tmp)
            os.replace(tmp, self.path(run_id))
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return self.path(run_id)

    def run_ids(self) -> list[str]:
        return sorted(p.stem for p in self.runs_dir.glob("*.parquet"))

    def meta(self, run_id: str) -> dict[str, Any]:
        md = pq.read_schema(self.path(run_id)).metadata or {}
        return json.loads(md[META_KEY])

    def trace(self, run_id: str) -> pd.DataFrame:
        return pq.read_table(self.path(run_id)).to_pandas()

    def summary(self) -> pd.DataFrame:
        """One row per finished run: its configuration and metrics."""
        rows = []
        for rid in self.run_ids():
            meta = self.meta(rid)
            row = {"run_id": rid, **_flat(meta.get("config", {})), **meta.get("metrics", {})}
            rows.append(row)
        return pd.DataFrame(rows)

    def write_summary(self) -> pd.DataFrame:
        df = self.summary()
        if not df.empty:
            tmp = self.root / "summary.parquet.tmp"
            df.drop(columns=[c for c in df.columns if df[c].dtype == object
                             and df[c].map(lambda v: isinstance(v, dict)).any()]).to_parquet(tmp)
            os.replace(tmp, self.root / "summary.parquet")
        return df


def _flat(config: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in config.items():
        out[k] = json.dumps(v, sort_keys=True) if isinstance(v, dict) else v
    return out


def _json_default(obj: Any) -> Any:
    try:
        return obj.tolist()
    except AttributeError:
        return str(obj)
