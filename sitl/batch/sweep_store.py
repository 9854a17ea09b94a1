"""A sweep's results on disk: Parquet parts while it runs, one Parquet file when it is done.

While a sweep runs, finished chunks are written as parts, ``OUT.parts/part-NNNNNN.parquet``,
each to a ``.tmp`` file, fsynced and renamed (a part is complete or absent, whatever kills
the process): a chunk at once when the last write is :data:`FLUSH_S` old, else with the
chunks that follow it within that second (so quick chunks do not make a file each).
``OUT.parts/sweep.json`` names the sweep (its design's identity). Rerun, the same sweep
reads the parts, skips their chunks and flies the rest; another sweep is refused, naming
the folder. When every chunk is there, the parts are merged into ``OUT`` (rows in chunk
order, so the file does not depend on which worker finished first, nor on interruptions),
with the design in the file's metadata (key ``formation.sweep``), and the folder is removed.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from sitl.batch.design import Chunk, Design, MissingExtraError
from sitl.batch.sweep import INT_METRICS, ChunkRows, metric_columns

FLUSH_S = 1.0
"""Finished chunks are written at most this often (each at once after a longer pause)."""
METADATA_KEY = b"formation.sweep"


def _arrow() -> tuple[Any, Any]:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise MissingExtraError("pyarrow", "a sweep's Parquet file") from None
    return pa, pq


def schema(design: Design) -> Any:
    """The rows' Arrow schema: ids, design values (typed from all points), metrics."""
    pa, _ = _arrow()
    fields = [
        pa.field("point", pa.int64()),
        pa.field("chunk", pa.int64()),
        pa.field("run", pa.int64()),
        pa.field("seed", pa.int64()),
    ]
    for key in design.keys:
        fields.append(pa.field(key, pa.array([v[key] for v in design.values]).type))
    fields.append(pa.field("claims_missed", pa.int64()))
    for column in metric_columns(len(design.scenarios[0].followers)):
        kind = pa.int64() if column.split(".", 1)[1] in INT_METRICS else pa.float64()
        fields.append(pa.field(column, kind))
    return pa.schema(fields)


class SweepStore:
    """The parts of a sweep at ``out`` (module docstring); ``done`` holds the finished
    chunks' indices."""

    def __init__(self, out: Path, design: Design) -> None:
        pa, pq = _arrow()
        self._pa, self._pq = pa, pq
        self.out = out
        self.parts = out.with_name(out.name + ".parts")
        self.design = design
        self.identity = design.identity
        self.schema = schema(design)
        self.metadata = {
            "identity": self.identity,
            "design": design.spec,
            "points": len(design.values),
            "chunks": len(design.chunks),
            "rows": design.total_runs,
        }
        self.done: set[int] = set()
        self.resumed_runs = 0
        self._buffer: list[Any] = []
        self._flushed_at = time.monotonic()
        self._next_part = 0
        self.complete = self._open()

    # ------------------------------------------------------------------ opening

    def _open(self) -> bool:
        """Read what is there; True when ``out`` already holds this sweep, complete."""
        if self.out.exists():
            theirs = self._identity_of(self.out)
            if theirs != self.identity:
                raise ValueError(
                    f"{self.out} exists and holds another sweep; remove it or choose another --out"
                )
            if not self.parts.exists():
                return True
        manifest = self.parts / "sweep.json"
        if self.parts.exists() and (manifest.exists() or any(self.parts.glob("part-*"))):
            try:
                theirs = json.loads(manifest.read_text()).get("identity")
            except (OSError, ValueError, AttributeError):
                theirs = None
            if theirs != self.identity:
                raise ValueError(
                    f"{self.parts} holds the parts of another sweep (or no sweep.json); "
                    "remove the folder or choose another --out"
                )
            self._read_parts()
        else:  # new (or killed before its first write)
            self.parts.mkdir(parents=True, exist_ok=True)
            _write_atomic(manifest, json.dumps(self.metadata, default=repr).encode())
        return False

    def _identity_of(self, path: Path) -> str | None:
        try:
            meta = self._pq.read_schema(path).metadata or {}
            return json.loads(meta.get(METADATA_KEY, b"{}")).get("identity")
        except (OSError, ValueError, self._pa.ArrowException):
            return None

    def _read_parts(self) -> None:
        for stray in self.parts.glob("*.tmp"):
            stray.unlink()
        for part in sorted(self.parts.glob("part-*.parquet")):
            try:
                chunks = self._pq.read_table(part, columns=["chunk", "run"])
            except (OSError, self._pa.ArrowException) as exc:
                raise ValueError(
                    f"{part}: unreadable part ({exc}); remove it to fly its chunks again"
                ) from None
            indices = set(chunks.column("chunk").to_pylist())
            self.done |= indices
            self.resumed_runs += chunks.num_rows
            self._next_part = max(self._next_part, int(part.stem.split("-")[1]) + 1)

    # ------------------------------------------------------------------ writing

    def add(self, chunk: Chunk, rows: ChunkRows) -> None:
        """Buffer a finished chunk; written at once if the last write is :data:`FLUSH_S`
        old, else by the next :meth:`add` or :meth:`tick` after that."""
        self._buffer.append(self._pa.Table.from_pydict(rows, schema=self.schema))
        self.done.add(chunk.index)
        self.tick()

    def tick(self) -> None:
        """Write the buffered chunks if the last write is :data:`FLUSH_S` old."""
        if time.monotonic() - self._flushed_at >= FLUSH_S:
            self.flush()

    def flush(self) -> None:
        """Write the buffered chunks as one part (atomically)."""
        if not self._buffer:
            return
        table = self._pa.concat_tables(self._buffer)
        path = self.parts / f"part-{self._next_part:06d}.parquet"
        tmp = path.with_name(path.name + ".tmp")
        self._pq.write_table(table, tmp)
        _fsync_rename(tmp, path)
        self._next_part += 1
        self._buffer = []
        self._flushed_at = time.monotonic()

    def finish(self) -> Any:
        """Merge the parts into ``out`` (every chunk must be done) and remove them; the
        table of every row."""
        if self.complete:
            return self._pq.read_table(self.out)
        self.flush()
        missing = len(self.design.chunks) - len(self.done)
        if missing:
            raise RuntimeError(f"{missing} chunks of the sweep are not done")
        parts = sorted(self.parts.glob("part-*.parquet"))
        table = self._pa.concat_tables(
            [self._pq.read_table(p, schema=self.schema) for p in parts]
        ).sort_by([("chunk", "ascending"), ("run", "ascending")])
        meta = {METADATA_KEY: json.dumps(self.metadata, default=repr).encode()}
        table = table.replace_schema_metadata(meta)
        tmp = self.out.with_name(self.out.name + ".tmp")
        self._pq.write_table(table, tmp)
        _fsync_rename(tmp, self.out)
        shutil.rmtree(self.parts)
        self.complete = True
        return table


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    _fsync_rename(tmp, path)


def _fsync_rename(tmp: Path, path: Path) -> None:
    with open(tmp, "rb") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, path)
