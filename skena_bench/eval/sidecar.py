"""The sidecar log beside a results file, and the lock that keeps one run per output.

The sidecar holds one JSON line per finished episode, appended by whoever finished it
(a worker process, a remote task's driver, the runner for an episode it had to abort),
so a killed run resumes from it without losing a finished episode.
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from skena_bench.errors import RunError


def sidecar_path(results: Path) -> Path:
    """The sidecar log beside a results file."""
    return results.with_name(results.name + ".partial.jsonl")


def lock_path(results: Path) -> Path:
    """The lock file beside a results file (holds the pid of the run writing it)."""
    return results.with_name(results.name + ".lock")


def append_line(path: Path, item: dict[str, Any]) -> None:
    """Append one JSON line with a single write under an exclusive lock, then fsync.

    Workers and the runner append to the same sidecar; one ``write`` per line under
    ``flock`` keeps lines whole, and a process killed mid-append leaves at most a
    cut last line, which ``read_sidecar(repair=True)`` removes.
    """
    data = (json.dumps(item) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
        os.fsync(fd)
    finally:
        os.close(fd)  # releases the flock


def _parse_lines(data: bytes) -> Iterator[dict[str, Any]]:
    for line in data.splitlines():
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(item, dict):
            yield item


def read_sidecar(path: Path, repair: bool = False) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """(header, records) of a sidecar log.

    A last line cut short by a kill is ignored; with ``repair=True`` it is also cut off the
    file, so the next appended record starts on a line of its own.
    """
    if not path.exists():
        return None, []
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        data = data[: data.rfind(b"\n") + 1]
        if repair:
            os.truncate(path, len(data))
    header, records = None, []
    for item in _parse_lines(data):
        if "header" in item:
            header = item
        else:
            records.append(item)
    return header, records


class SidecarChanged(RunError):
    """Something other than the run rewrote, replaced or cut its sidecar (an agent, a user); ``records`` holds
    what the run had received by then, for the runner to write back."""

    records: list[dict[str, Any]] = []


class SidecarTail:
    """The records appended to a sidecar since the last look; SidecarChanged when the file was replaced or cut
    (appends only ever make it longer)."""

    def __init__(self, path: Path):
        self.path = path
        status = path.stat()
        self.inode, self.offset = status.st_ino, status.st_size

    def read(self) -> list[dict[str, Any]]:
        with open(self.path, "rb") as f:
            status = os.fstat(f.fileno())
            if status.st_ino != self.inode or status.st_size < self.offset:
                raise SidecarChanged(f"{self.path} was replaced or cut while the run appended to it")
            f.seek(self.offset)
            data = f.read()
        data = data[: data.rfind(b"\n") + 1]
        self.offset += len(data)
        items = list(_parse_lines(data))  # a line cut by a killed writer is skipped, as read_sidecar does
        if any("header" in item for item in items):
            raise SidecarChanged(f"{self.path} got a second header: something other than the run wrote to it")
        return items


def write_sidecar(path: Path, header: dict[str, Any], records: list[dict[str, Any]]) -> None:
    """Replace the sidecar with ``header`` and ``records`` (atomically), as if the run had only appended them."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    for item in [header, *records]:
        append_line(tmp, item)
    os.replace(tmp, path)


@contextmanager
def output_lock(results: Path) -> Iterator[None]:
    """Hold the exclusive lock on ``results`` for one run; RunError when another run holds it."""
    path = lock_path(results)
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise RunError(f"cannot write beside {results}: {exc.strerror}; choose another --out") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunError(
                f"another run (pid {owner}) is writing {results}; wait for it to end, or choose another --out"
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:  # else the previous holder removed the file between our open and our lock: try again
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    try:
        yield
    finally:
        path.unlink(missing_ok=True)
        os.close(fd)
