"""Atomic file writes: a temp file beside the target, fsync, then os.replace.

A file under its final name is therefore always whole (the old version or the new one),
whatever kills the writer; on an error the temp file is removed (a SIGKILL leaves it:
`remove_temp_files` is for whoever owns the folder next). Files get the usual permissions
(0666 less the umask; mkstemp alone would leave 0600).
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

_UMASK = os.umask(0)
os.umask(_UMASK)


def write_atomic(path: str | os.PathLike, write: Callable[[BinaryIO], Any]) -> Path:
    """Write through `write(binary_file)` into a temp file beside `path`, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        if e.filename is None and e.errno is not None:  # a failed write names no file
            raise OSError(e.errno, e.strerror, str(path)) from e
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def is_temp_name(name: str) -> bool:
    """Whether a file name is one of write_atomic's temp names (`.<target>.<random>.tmp`)."""
    return name.startswith(".") and name.endswith(".tmp") and name.count(".") >= 3


def remove_temp_files(folder: str | os.PathLike, recursive: bool = True) -> list[Path]:
    """Delete the temp files a killed writer left in `folder` (a SIGKILL skips the clean-up
    above); only call it while no writer can be active there. Returns what was removed."""
    folder = Path(folder)
    found = folder.rglob(".*.tmp") if recursive else folder.glob(".*.tmp")
    removed = []
    for path in found:
        if path.is_file() and is_temp_name(path.name):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    return write_atomic(path, lambda f: f.write(data))


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(obj: Any, path: str | os.PathLike, indent: int | None = 2) -> Path:
    """`obj` as JSON (UTF-8, trailing newline); serialises fully before touching disk."""
    return write_text_atomic(path, json.dumps(obj, indent=indent) + "\n")


def write_parquet_atomic(frame: Any, path: str | os.PathLike) -> Path:
    """A pandas DataFrame (without its index) as Parquet."""
    return write_atomic(path, lambda f: frame.to_parquet(f, index=False))
