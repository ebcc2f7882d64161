"""Results store: one Parquet file per finished run, written atomically.

Layout of a results folder::

    runs/<run_id>.parquet   step trace; the run's configuration and summary metrics
                            are stored in the file's schema metadata, with a checksum
    runs/corrupt/           run files that failed their check, moved aside (never deleted)
    summary.parquet         one row per finished run (rebuilt from the run files)

A run file appears only complete (temporary file + ``os.replace``), so a study
killed at any moment leaves finished runs intact, and re-running it skips them.
Every run file is checked (:mod:`mpcbench.integrity`) before it counts as finished:
a truncated, foreign or altered one is named in one line on stderr, moved to
``runs/corrupt/`` and counts as unfinished, so a resumed study runs it again.
"""

from __future__ import annotations

import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mpcbench import atomic
from mpcbench.integrity import META_KEY, CorruptRunError, check_run_file, with_checksum

__all__ = ["META_KEY", "ResultsStore", "run_file"]


def run_file(root: str | Path, run_id: str) -> Path:
    """Where the file of run ``run_id`` lives in results folder ``root`` (if it exists)."""
    return Path(root) / "runs" / f"{run_id}.parquet"


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr)


class ResultsStore:
    """A results folder; ``notify`` gets the one-line notice of each corrupt file."""

    def __init__(self, root: str | Path, notify: Callable[[str], None] = _to_stderr):
        self.root = Path(root)
        self.runs_dir = self.root / "runs"
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self.notify = notify
        self._checked: dict[Path, tuple[int, int]] = {}  # file -> (mtime, size) when good

    def path(self, run_id: str) -> Path:
        return run_file(self.root, run_id)

    def has(self, run_id: str) -> bool:
        """Whether the run is finished: its file exists and passes its check."""
        return self._verified(self.path(run_id))

    def _verified(self, path: Path) -> bool:
        try:
            stat = path.stat()
        except FileNotFoundError:
            return False
        if self._checked.get(path) == (stat.st_mtime_ns, stat.st_size):
            return True
        try:
            check_run_file(path)
        except CorruptRunError as exc:
            self.quarantine(path, str(exc))
            return False
        self._checked[path] = (stat.st_mtime_ns, stat.st_size)
        return True

    def quarantine(self, path: Path, reason: str) -> Path:
        """Move a bad run file to ``runs/corrupt/`` (a free name there) and say so.

        Where the folder cannot be written, the file stays and is only skipped.
        """
        self._checked.pop(path, None)
        corrupt = self.runs_dir / "corrupt"
        target, n = corrupt / path.name, 0
        while target.exists():
            n += 1
            target = corrupt / f"{path.name}.{n}"
        try:
            corrupt.mkdir(exist_ok=True)
            shutil.move(path, target)
        except OSError as exc:
            self.notify(f"mpcbench: run file {path} is corrupt ({reason}); skipped (cannot "
                        f"move it aside: {exc.strerror or exc})")
            return path
        self.notify(f"mpcbench: run file {path} is corrupt ({reason}); moved to {target}, "
                    "it counts as unfinished")
        return target

    def write(self, run_id: str, trace: pd.DataFrame, meta: dict[str, Any]) -> Path:
        table = pa.Table.from_pandas(trace, preserve_index=False)
        table = with_checksum(table, json.dumps(meta, default=_json_default).encode())
        with atomic.atomic_path(self.path(run_id)) as tmp:
            pq.write_table(table, tmp)
        return self.path(run_id)

    def run_ids(self) -> list[str]:
        """Ids of the finished runs; files that fail their check are moved aside."""
        return sorted(p.stem for p in sorted(self.runs_dir.glob("*.parquet"))
                      if self._verified(p))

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
            with atomic.atomic_path(self.root / "summary.parquet") as tmp:
                df.drop(columns=[c for c in df.columns if df[c].dtype == object
                                 and df[c].map(lambda v: isinstance(v, dict)).any()]
                        ).to_parquet(tmp)
        return df


def _flat(config: dict[str, Any]) -> dict[str, Any]:
    """Configuration values as table cells: tables and lists (a reference solver's
    ``[name, options]``) as JSON text, so every summary column has one Arrow type."""
    out = {}
    for k, v in config.items():
        out[k] = (json.dumps(v, sort_keys=True, default=_json_default)
                  if isinstance(v, (dict, list, tuple)) else v)
    return out


def _json_default(obj: Any) -> Any:
    try:
        return obj.tolist()
    except AttributeError:
        return str(obj)
