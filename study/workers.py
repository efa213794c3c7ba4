"""Local worker processes that end with the process that started them: the campaigns' and the Monte Carlo's.

- A parent that dies, however (even ``kill -9``), takes its workers with it:
  Linux's ``PR_SET_PDEATHSIG`` sends them SIGKILL; elsewhere they end when
  their task pipe closes.
- Ctrl-C is the parent's to handle. A terminal sends SIGINT to the whole
  process group, and a worker that took it would drop its task, print a
  traceback of its own and go on with the next queued one. So the workers
  ignore SIGINT, and the parent, interrupted, kills them at once instead of
  waiting for the tasks already handed to them.

Examples
--------
>>> from study.workers import worker_pool
>>> with worker_pool(2) as ex:
...     sorted(ex.map(abs, [-2, 1]))
[1, 2]
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from .errors import StudyError

# workers per CPU at most: each is a Python of about 180 MB with the kernel loaded; beyond a few per CPU they only
# share the CPUs and fill the memory (--workers 1000 was taken)
WORKERS_PER_CPU = 4


def check_workers(workers) -> int:
    """``workers`` if it is a whole number in ``[1, WORKERS_PER_CPU x CPUs]``; a one-line StudyError otherwise."""
    cpus = os.cpu_count() or 1
    if isinstance(workers, bool) or not hasattr(workers, "__index__"):  # an int, numpy's too; not 2.0
        raise StudyError(f"--workers must be a whole number >= 1, got {workers!r}")
    workers = int(workers)
    if workers < 1:
        raise StudyError(f"--workers must be >= 1, got {workers}")
    if workers > WORKERS_PER_CPU * cpus:
        raise StudyError(f"--workers {workers} is more than {WORKERS_PER_CPU} per CPU of this machine ({cpus} CPUs); "
                         f"use at most {WORKERS_PER_CPU * cpus}")
    return workers


def _start_worker(parent_pid: int) -> None:
    """Worker initializer: ignore Ctrl-C (the parent's), end with the parent (module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            return
        if os.getppid() != parent_pid:  # the parent went before the call above: nobody will kill this worker
            os._exit(1)


@contextlib.contextmanager
def worker_pool(workers: int):
    """A ``ProcessPoolExecutor`` of ``workers`` processes whose workers end with this process.

    Leaving the block normally waits for the tasks; an exception (Ctrl-C
    included) kills the workers at once, their queued tasks dropped, and goes
    on; a worker that died (``BrokenProcessPool``) is re-raised once the
    others have ended.
    """
    ex = ProcessPoolExecutor(max_workers=workers, initializer=_start_worker, initargs=(os.getpid(),))
    try:
        yield ex
    except BrokenProcessPool:
        # wait for the executor's manager thread, which ends the other workers and closes its wake-up pipe: left
        # running, it raced the interpreter's exit hook that writes to that pipe, and Python 3.11 printed an
        # "Exception ignored ... Bad file descriptor" traceback after the one-line error (seen once in CI)
        ex.shutdown(wait=True, cancel_futures=True)
        raise
    except BaseException:
        _kill_workers(ex)
        raise
    ex.shutdown(wait=True)


def _kill_workers(ex: ProcessPoolExecutor) -> None:
    """End ``ex`` now: its workers killed (shutdown alone waits at exit for the tasks they were given)."""
    processes = list((getattr(ex, "_processes", None) or {}).values())  # CPython's; shutdown() forgets them
    for p in processes:
        with contextlib.suppress(OSError, ValueError):
            p.kill()
    ex.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        with contextlib.suppress(OSError, ValueError, AssertionError):
            p.join(timeout=5)
