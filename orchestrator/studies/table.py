"""The results table of a study: results.csv, one row per run, appended (and flushed to disk)
as each run finishes, so that a stopped study keeps every finished run and resumes with the
missing ones; at the end rewritten in the plan's order, and written as results.parquet.

Cells: floats as repr (exact round trip, "inf" and "nan" included), bools as True/False, no
value as an empty cell; read back typed.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from orchestrator.errors import UsageError

from .plan import run_key
from .worker import ERROR, LOG, WALL

INTEGER = re.compile(r"-?\d+")
TEXT_COLUMNS = {ERROR, LOG, "method"}


class ResultsTable:
    """The rows of `path` by run key; `add` appends a row, `write` rewrites in order."""

    def __init__(self, path: Path, key_columns: Sequence[str]) -> None:
        self.path = path
        self.key_columns = list(key_columns)
        self.columns = [*self.key_columns, ERROR, WALL]
        self.rows: dict[str, dict[str, Any]] = {}
        if path.exists():
            self._read()

    def key_of(self, row: dict[str, Any]) -> str:
        return run_key([row[c] for c in self.key_columns])

    def add(self, row: dict[str, Any]) -> None:
        """Record a finished run: appended when its columns are known, else the file is
        rewritten with the new columns; flushed and synced either way."""
        self.rows[self.key_of(row)] = row
        new = [c for c in row if c not in self.columns]
        if new or not self.path.exists():
            self.columns += new
            self._rewrite(self.rows.values())
            return
        with self.path.open("a", newline="") as f:
            f.write(self._lines([row], header=False))
            f.flush()
            os.fsync(f.fileno())

    def ordered(self, keys: Sequence[str]) -> list[dict[str, Any]]:
        """The rows in the order of `keys`, then the other rows of the file (from earlier
        runs of the study with other values) in file order."""
        first = [self.rows[k] for k in keys if k in self.rows]
        wanted = set(keys)
        return first + [r for k, r in self.rows.items() if k not in wanted]

    def write(self, keys: Sequence[str]) -> list[Path]:
        """Rewrite results.csv in the order of `keys` and write results.parquet beside it."""
        rows = self.ordered(keys)
        self.rows = {self.key_of(r): r for r in rows}
        self._rewrite(rows)
        parquet = self.path.with_suffix(".parquet")
        write_parquet(rows, self.columns, parquet)
        return [self.path, parquet]

    def _read(self) -> None:
        with self.path.open(newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None:
                return
            if header[: len(self.key_columns)] != self.key_columns:
                raise UsageError(
                    f"{self.path}: a table of other keys ({', '.join(header[:4])}, …); "
                    "choose another --out"
                )
            self.columns = header
            for cells in reader:
                if len(cells) != len(header):
                    continue  # a line cut short by a crash: that run is not done
                row = {c: parse_cell(c, v) for c, v in zip(header, cells, strict=True)}
                self.rows[self.key_of(row)] = row
        self._rewrite(self.rows.values())  # without a cut line, so appends stay aligned

    def _rewrite(self, rows: Iterable[dict[str, Any]]) -> None:
        tmp = self.path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            f.write(self._lines(rows, header=True))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)

    def _lines(self, rows: Iterable[dict[str, Any]], header: bool) -> str:
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        if header:
            writer.writerow(self.columns)
        for row in rows:
            writer.writerow([format_cell(row.get(c)) for c in self.columns])
        return buffer.getvalue()


def format_cell(value: Any) -> str:
    """A cell of results.csv."""
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def parse_cell(column: str, text: str) -> Any:
    """A cell of results.csv back as the value format_cell wrote."""
    if text == "":
        return None
    if column in TEXT_COLUMNS:
        return text
    if text in ("True", "False"):
        return text == "True"
    if INTEGER.fullmatch(text):
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


def write_parquet(rows: list[dict[str, Any]], columns: Sequence[str], path: Path) -> None:
    """`rows` as a parquet file: numbers as float64 (int64 when all are integers), bools,
    strings; no value is null."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {}
    for c in columns:
        values = [r.get(c) for r in rows]
        present = [v for v in values if v is not None]
        if present and all(isinstance(v, bool) for v in present):
            arrays[c] = pa.array(values, pa.bool_())
        elif present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
            arrays[c] = pa.array(values, pa.int64())
        elif all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
            arrays[c] = pa.array([None if v is None else float(v) for v in values], pa.float64())
        else:
            arrays[c] = pa.array([None if v is None else str(v) for v in values], pa.string())
    tmp = path.with_suffix(".parquet.tmp")
    pq.write_table(pa.table(arrays), tmp)
    os.replace(tmp, path)


def is_number(value: Any) -> bool:
    """An int or float (not a bool), finite or not."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def finite(value: Any) -> bool:
    """A finite number."""
    return is_number(value) and math.isfinite(value)
