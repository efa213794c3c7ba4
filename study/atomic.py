"""Atomic file writes: a file appears whole (written to a temporary file, then renamed) or not at all.

The file gets the mode an ordinary ``open(path, "w")`` would give it,
``0o666 & ~umask``, not the ``0o600`` of :func:`tempfile.mkstemp`.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import StudyError


def current_umask() -> int:
    """The process's umask, read without changing it where the system allows.

    Linux reports it in ``/proc/self/status`` (a thread-safe read); elsewhere it is
    read by setting and restoring it, which another thread creating a file at
    that instant could see.

    Returns
    -------
    int
        The umask, e.g. ``0o022``.
    """
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path, write, make_dirs: bool = False) -> None:
    """Call ``write(tmp_path)``, then rename the temporary file onto ``path``.

    Parameters
    ----------
    path : str or Path
    write : callable
        Writes the content to the path it is given.
    make_dirs : bool
        Create missing parent folders; otherwise a missing folder is a StudyError.

    Raises
    ------
    StudyError
        One line naming ``path``, on any OSError; ``path`` is then left as it was.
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
        # mkstemp made it 0600; give it the user's mode before it becomes visible under its name
        os.chmod(tmp, 0o666 & ~current_umask())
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
