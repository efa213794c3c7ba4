"""Atomic file writes: a file appears whole (written to a temporary file, then renamed) or not at all."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import StudyError


def atomic_write(path, write, make_dirs: bool = False) -> None:
    """Call ``write(tmp_path)``, then rename the temporary file onto ``path``.

    Parameters
    ----------
    path : str or Path
    write : callable
        Writes the content to the path it is given.
    make_dirs : bool
        Create missing parent folders; otherwise a missing folder is a StudyError.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if make_dirs:
        parent.mkdir(parents=True, exist_ok=True)
    elif not parent.exists():
        raise StudyError(f"cannot write {path}: folder {parent} does not exist")
    fd, tmp = tempfile.mkstemp(dir=parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        raise StudyError(f"cannot write {path}: {exc.strerror}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` atomically (and durably: fsync before the rename), creating folders."""

    def write(tmp):
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())

    atomic_write(path, write, make_dirs=True)
