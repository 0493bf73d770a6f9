"""Results on disk: one JSON-lines file per job, written record by record.

Record types (the ``type`` field): one ``start`` (configuration, machine, commit), one ``episode`` per
finished episode, written and fsync'ed when the episode ends, ``eval`` for each deterministic evaluation
(:mod:`benchmarks.harness.evaluation`), ``resume`` where a killed job continued from a checkpoint, and a
final ``done`` marker. A file without
``done`` belongs to an unfinished job (see :mod:`benchmarks.harness.jobs` for how it is resumed).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None  # type: ignore[assignment]


def now() -> str:
    """The current UTC time in ISO format, to the second."""
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


def write_report(folder: Path, name: str, result: dict[str, Any], text: str) -> None:
    """Write an experiment's figures to ``folder/name.json`` and its markdown report to ``folder/name.md``,
    and print the report."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
    (folder / f"{name}.md").write_text(text)
    print(text)


def scan_records(path: Path) -> tuple[list[dict[str, Any]], int | None]:
    """The records of a job file up to its first unreadable line, and that line's number (1-based) when it
    is not the last line, i.e. when the file is corrupt rather than cut short by a kill (else None)."""
    records: list[dict[str, Any]] = []
    with open(path) as f:
        lines = f.readlines()
    for number, line in enumerate(lines, 1):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            return records, (number if number < len(lines) else None)
    return records, None


def read_records(path: Path) -> list[dict[str, Any]]:
    """All records of a job file; a line cut short by a kill (always the last) is dropped, and so is
    everything from a corrupt line on (:func:`scan_records` says which)."""
    return scan_records(path)[0]


def job_status(path: Path) -> str:
    """``"missing"``, ``"done"`` (ends with a done record) or ``"partial"``."""
    if not path.exists():
        return "missing"
    records = read_records(path)
    return "done" if records and records[-1].get("type") == "done" else "partial"


def set_aside(path: Path, label: str = "partial") -> Path:
    """Rename a job file to the first free ``<name>.<label>-<n>`` and return the new path.

    ``partial`` for an unfinished job, ``previous`` for a finished one that is run again on request.
    """
    n = 1
    while (target := path.with_name(f"{path.name}.{label}-{n}")).exists():
        n += 1
    path.rename(target)
    return target


class JobBusyError(RuntimeError):
    """Another process holds the job's lock: it is running that job now."""


@contextlib.contextmanager
def job_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``<job file>.lock`` while a job runs, or raise :class:`JobBusyError`.

    Two ``run`` commands over one results tree would otherwise both take an unfinished job, and the second
    would set aside the file the first is still writing. The lock is an ``flock`` (released by the kernel
    when its holder dies, so a killed run never leaves a stale lock); the lock file stays, as deleting it
    would race with a process opening it. Platforms without ``fcntl`` (Windows) run unlocked.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = path.with_name(f"{path.name}.lock")
    with open(lock, "a") as f:
        if fcntl is not None:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise JobBusyError(f"another process is running this job (it holds {lock})") from None
        yield


class RecordWriter:
    """Appends records to a new job file; refuses to open an existing one, so nothing is overwritten,
    unless it continues a checkpointed job.

    :param path: the job file.
    :param resume_at: continue an existing file from this byte offset (a checkpoint's place in the log):
        the records after it, written after the checkpoint by the killed run, are cut off, so that the
        resumed run writes each of them once. None: a new file.
    """

    def __init__(self, path: Path, resume_at: int | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume_at is None:
            self._file = open(self.path, "x")  # noqa: SIM115 - closed by close() / the context manager
        else:
            self._file = open(self.path, "r+")  # noqa: SIM115
            self._file.truncate(resume_at)
            self._file.seek(resume_at)

    @property
    def offset(self) -> int:
        """Bytes written so far: where a checkpoint taken now puts the job in its log."""
        return self._file.tell()

    def write(self, record: dict[str, Any]) -> None:
        """Write one record and force it to disk: a kill afterwards cannot lose it."""
        self._file.write(json.dumps(record, allow_nan=True) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> RecordWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


@dataclass
class JobRecords:
    """The parsed file of one job."""

    path: Path
    start: dict[str, Any] | None
    episodes: list[dict[str, Any]]
    done: dict[str, Any] | None
    #: Number of a corrupt line inside the file (records from it on are not read), or None.
    corrupt_line: int | None = None
    #: Deterministic evaluations, in order.
    evals: list[dict[str, Any]] = field(default_factory=list)
    #: Resumptions from a checkpoint.
    resumes: list[dict[str, Any]] = field(default_factory=list)

    @property
    def finished(self) -> bool:
        return self.done is not None

    def describe(self) -> str:
        """The file as ``suite/profile/task/algorithm/seed<k>.jsonl``, with the corrupt line if any."""
        name = "/".join(self.path.parts[-5:])
        return name if self.corrupt_line is None else f"{name} (line {self.corrupt_line} is corrupt)"


def load_job(path: Path) -> JobRecords:
    """Parse one job file."""
    records, corrupt_line = scan_records(path)
    by_type: dict[str, list[dict[str, Any]]] = {
        "start": [],
        "episode": [],
        "done": [],
        "eval": [],
        "resume": [],
    }
    for r in records:
        by_type.setdefault(r.get("type", ""), []).append(r)
    start = by_type["start"][0] if by_type["start"] else None
    done = by_type["done"][-1] if by_type["done"] else None
    return JobRecords(path, start, by_type["episode"], done, corrupt_line, by_type["eval"], by_type["resume"])


def load_results(results_dir: Path, suite: str | None = None, profile: str | None = None) -> list[JobRecords]:
    """Every job file under ``results_dir`` (set-aside partial files excluded), filtered by suite/profile."""
    pattern = f"{suite or '*'}/{profile or '*'}/*/*/seed*.jsonl"
    return [load_job(p) for p in sorted(Path(results_dir).glob(pattern))]
