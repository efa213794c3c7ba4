"""Atomic file writes: a file appears whole (written to a temporary file, then renamed) or not at all.

The file gets the mode an ordinary ``open(path, "w")`` would give it,
``0o666 & ~umask``, not the ``0o600`` of :func:`tempfile.mkstemp`.

A write that fails leaves what was on disk as it was and raises one line
naming the path and the reason: a :class:`~study.errors.StudyError` when the
user can fix it by choosing another path (:data:`USER_PATH_ERRNOS`: a missing
or unwritable folder, a parent that is a file, a target that is a folder, a
read-only file system), a :class:`~study.errors.ToolError` otherwise (a full
disk, an I/O error).
"""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

from .errors import StudyError, ToolError

# a write that fails with one of these is the user's path to change; any other errno is the tool's failure
USER_PATH_ERRNOS = frozenset({errno.EACCES, errno.EPERM, errno.ENOENT, errno.ENOTDIR, errno.EISDIR, errno.EROFS,
                              errno.ENAMETOOLONG, errno.ELOOP, errno.EEXIST})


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


def _folder(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def _reason(path: Path, exc: OSError) -> str:
    """Why ``path`` cannot be written, in the user's terms."""
    if exc.errno in (errno.ENOTDIR, errno.EEXIST):
        for p in path.parents:
            if p.exists() and not p.is_dir():
                return f"{p} is a file, not a folder"
    if exc.errno == errno.ENOENT:
        if _folder(path).is_dir():  # /proc and the like: a folder that takes no new files
            return f"folder {_folder(path)} takes no new files ({exc.strerror})"
        return f"folder {_folder(path)} does not exist"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return f"folder {_folder(path)} is not writable ({exc.strerror})"
    if exc.errno == errno.EISDIR:
        return f"{path} is a folder"
    return exc.strerror or str(exc)


def write_error(path, exc: OSError) -> Exception:
    """The one-line error for a failed write of ``path``: StudyError for a path to change, ToolError otherwise."""
    path = Path(path)
    if exc.errno in USER_PATH_ERRNOS:
        return StudyError(f"cannot write {path}: {_reason(path, exc)}; choose another path")
    return ToolError(f"cannot write {path}: {exc.strerror or exc} (errno {exc.errno}); nothing was replaced")


def check_writable(path) -> Path:
    """Check, before any work, that ``path`` can be written: its folder exists and takes a file, it is no folder.

    A temporary file is created in the folder and removed again (the only test that
    holds for every file system and for root).

    Raises
    ------
    StudyError
        One line naming the path and the reason.
    """
    path = Path(path)
    if str(path).strip() == "":
        raise StudyError("an output path is empty; name a file")
    if path.is_dir():
        raise StudyError(f"cannot write {path}: it is a folder; name a file")
    try:
        fd, tmp = tempfile.mkstemp(dir=_folder(path), prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise write_error(path, exc) from None
    os.close(fd)
    os.unlink(tmp)
    return path


def check_folder(path) -> Path:
    """Check, before any work and without creating anything, that folder ``path`` can take files.

    It is a writable folder, or it does not exist yet and its nearest existing
    ancestor is a writable folder (it is then created when the first file is written).

    Raises
    ------
    StudyError
        One line naming the folder and the reason.
    """
    if str(path).strip() == "":
        raise StudyError("an output folder is empty; name a folder")
    folder = Path(path)
    base = folder
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise StudyError(f"cannot write into {folder}: {base} is a file, not a folder; choose another path")
    try:
        fd, tmp = tempfile.mkstemp(dir=base, prefix=".probe.", suffix=".tmp")
    except OSError as exc:
        raise StudyError(f"cannot write into {folder}: {_reason(base / 'x', exc)}; choose another path") from None
    os.close(fd)
    os.unlink(tmp)
    return folder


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
    StudyError, ToolError
        One line naming ``path`` (:func:`write_error`), on any OSError; ``path`` is then left as it was.
    """
    path = Path(path)
    parent = _folder(path)
    tmp = None
    try:
        if make_dirs:
            parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        write(tmp)
        # mkstemp made it 0600; give it the user's mode before it becomes visible under its name
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except OSError as exc:
        raise write_error(path, exc) from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` atomically (and durably: fsync before the rename), creating folders."""

    def write(tmp):
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())

    atomic_write(path, write, make_dirs=True)


def move(src, dst) -> None:
    """Rename ``src`` onto ``dst`` (atomic on one file system), creating ``dst``'s folder; errors as :func:`atomic_write`."""
    dst = Path(dst)
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dst)
    except OSError as exc:
        raise write_error(dst, exc) from None
