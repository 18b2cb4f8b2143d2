"""A campaign's results on disk, appended one finished run at a time, that survive a crash.

``OUT/runs.csv`` holds one row per finished run, ``OUT/encounters.csv`` one row per encounter
(tools.encounters) of those runs. A run is stored by two appends, each one ``write`` of whole
lines to a file opened ``O_APPEND`` and then fsync'ed: first its encounter rows, then its run
row. The run row is the commit: a run is finished if and only if its row is in runs.csv.

A crash (SIGKILL, power loss) can leave at most a torn last line in either file and encounter
rows of a run whose run row never came. :meth:`ResultStore.open` repairs both before anything
is appended (cut the torn line; drop encounter rows of uncommitted runs, rewritten through a
temporary file and ``os.replace``), so every committed run appears exactly once in each file
and a resumed campaign runs only the uncommitted ones. ``retry_errors`` also drops the rows of runs
that raised (their ``error`` column set; such a run stores no encounter rows), so that they run again:
for a failure of the machine, not of the run (a worker's scratch directory removed under it, a full
disk). One campaign at a time: a second
process on the same folder is refused (``flock`` on OUT/.lock).
"""

from __future__ import annotations

import csv
import fcntl
import io
import os
from pathlib import Path
from typing import Iterable, Mapping, Sequence

RUNS_FILE = "runs.csv"
ENCOUNTERS_FILE = "encounters.csv"


class StoreError(RuntimeError):
    """The folder holds results that cannot be continued (other columns, another campaign running)."""


def _csv_lines(fields: Sequence[str], rows: Iterable[Mapping]) -> bytes:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields), extrasaction="ignore", lineterminator="\n")
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return buf.getvalue().encode()


def _header(fields: Sequence[str]) -> bytes:
    return (",".join(fields) + "\n").encode()


def _cut_torn_tail(path: Path) -> int:
    """Truncate ``path`` after its last newline; return the bytes cut."""
    data = path.read_bytes()
    keep = data.rfind(b"\n") + 1
    if keep < len(data):
        with open(path, "r+b") as f:
            f.truncate(keep)
            os.fsync(f.fileno())
    return len(data) - keep


def _rewrite(path: Path, fields: Sequence[str], rows: Sequence[Mapping]) -> None:
    """Replace ``path`` by ``rows`` at once (a temporary file, fsync, ``os.replace``): a crash leaves
    the old file or the new one, never a mix."""
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "wb") as f:
        f.write(_header(fields) + _csv_lines(fields, rows))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_rows(path: Path) -> list[dict[str, str]]:
    """Rows of a store file as strings (complete lines only)."""
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


class ResultStore:
    """Append-only runs.csv + encounters.csv of one campaign folder; see the module docstring."""

    def __init__(self, out_dir: Path, run_fields: Sequence[str], encounter_fields: Sequence[str]):
        self.out_dir = Path(out_dir)
        self.run_fields, self.encounter_fields = tuple(run_fields), tuple(encounter_fields)
        self.runs_path = self.out_dir / RUNS_FILE
        self.encounters_path = self.out_dir / ENCOUNTERS_FILE
        self._lock = None
        self._fds: dict[str, int] = {}
        self.done: set[str] = set()
        self.errored: set[str] = set()   # stored runs whose row names an error (in done too)
        self.repaired = {"torn_bytes": 0, "orphan_encounters": 0, "error_rows": 0}

    # -- opening --------------------------------------------------------------------------
    def exists(self) -> bool:
        return self.runs_path.exists()

    def open(self, *, resume: bool, retry_errors: bool = False) -> "ResultStore":
        """Lock the folder; create the files, or (``resume``) repair and continue them; with
        ``retry_errors`` the runs whose row names an error are dropped, to be run again."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.out_dir / ".lock", "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise StoreError(f"{self.out_dir}: another campaign is writing here") from None
        if self.exists() and not resume:
            self.close()
            raise StoreError(f"{self.out_dir} already holds a campaign: pass --resume to continue it, "
                             f"or choose another --out")
        for path, fields in ((self.runs_path, self.run_fields), (self.encounters_path, self.encounter_fields)):
            if not path.exists() or path.stat().st_size == 0:
                path.write_bytes(_header(fields))
                continue
            self.repaired["torn_bytes"] += _cut_torn_tail(path)
            with open(path, newline="") as f:
                header = next(csv.reader(f), [])
            if tuple(header) != fields:
                self.close()
                raise StoreError(f"{path}: columns {header} differ from this version's {list(fields)}; "
                                 f"continue it with the version that wrote it, or choose another --out")
        rows = read_rows(self.runs_path)
        if retry_errors:
            rows = self._drop_error_rows(rows)
        self.done = {r["run_id"] for r in rows}
        self.errored = {r["run_id"] for r in rows if r.get("error")}
        self._drop_orphans()
        for name, path in (("runs", self.runs_path), ("encounters", self.encounters_path)):
            self._fds[name] = os.open(path, os.O_WRONLY | os.O_APPEND)
        return self

    def _drop_orphans(self) -> None:
        rows = read_rows(self.encounters_path)
        keep = [r for r in rows if r["run_id"] in self.done]
        if len(keep) < len(rows):
            _rewrite(self.encounters_path, self.encounter_fields, keep)
            self.repaired["orphan_encounters"] += len(rows) - len(keep)

    def _drop_error_rows(self, rows: list[dict[str, str]]) -> list[dict[str, str]]:
        keep = [r for r in rows if not r.get("error")]
        if len(keep) < len(rows):
            _rewrite(self.runs_path, self.run_fields, keep)
            self.repaired["error_rows"] += len(rows) - len(keep)
        return keep

    # -- appending ------------------------------------------------------------------------
    def append(self, row: Mapping, encounters: Sequence[Mapping]) -> None:
        """Store one finished run: its encounter rows, then (the commit) its run row."""
        run_id = row["run_id"]
        if run_id in self.done:
            raise StoreError(f"run {run_id!r} is stored already")
        if encounters:
            self._write("encounters", _csv_lines(self.encounter_fields, [{**e, "run_id": run_id} for e in encounters]))
        self._write("runs", _csv_lines(self.run_fields, [row]))
        self.done.add(run_id)

    def _write(self, name: str, data: bytes) -> None:
        fd = self._fds[name]
        n = os.write(fd, data)
        if n != len(data):   # a regular file writes whole or raises; this is the guard for the rest
            raise OSError(f"short write to {name}: {n} of {len(data)} bytes")
        os.fsync(fd)

    def close(self) -> None:
        for fd in self._fds.values():
            os.close(fd)
        self._fds.clear()
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def __enter__(self) -> "ResultStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
