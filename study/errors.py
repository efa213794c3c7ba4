"""The two exception types the command lines turn into one line, and the one place that does it.

=============  =====  ==============================================================
exception      exit   meaning; what the line says
=============  =====  ==============================================================
StudyError     2      bad input from the user; what is wrong and what to change
ToolError      1      the tool failed (integrator, disk, worker, scheduler); what
                      failed and where the details are
any other      1      a bug; the exception and how to see its traceback
=============  =====  ==============================================================

``KeyboardInterrupt`` exits with 130 and a closed standard output (``... | head``)
with 0. Setting ``BACKLASH_STUDY_DEBUG=1`` (or ``--debug`` on the command line)
prints the full traceback after the line.
"""

from __future__ import annotations

import os
import sys
import traceback

EXIT_OK, EXIT_TOOL, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
DEBUG_ENV = "BACKLASH_STUDY_DEBUG"


class StudyError(ValueError):
    """Bad input from the user: a model file, a gain, a variant, a setting, an output path.

    The message is one line that says what is wrong and how to fix it; the
    command line prints it on standard error and exits with status 2.
    """


class ToolError(RuntimeError):
    """A failure of the tool, not of the input: an integrator, a disk write, a worker, a scheduler.

    The message is one line that says what failed and where the details are;
    the command line prints it on standard error and exits with status 1.
    """


def debug_enabled() -> bool:
    """Whether ``BACKLASH_STUDY_DEBUG`` asks for tracebacks (any value but empty, ``0``, ``false``, ``no``)."""
    return os.environ.get(DEBUG_ENV, "").strip().lower() not in ("", "0", "false", "no")


def one_line(text: str) -> str:
    """``text`` on one line: its lines joined by ``'; '`` (a message must never break the one-line rule)."""
    return "; ".join(s.strip() for s in str(text).splitlines() if s.strip())


def run_guarded(prog: str, command, debug: bool = False) -> int:
    """Run ``command()`` and turn what it raises into one line on standard error and an exit status.

    Parameters
    ----------
    prog : str
        The program's name, the line's prefix (``backlash-study: error: ...``).
    command : callable
        Takes no argument and returns the exit status.
    debug : bool
        Print the traceback after the line (also when :func:`debug_enabled`).

    Returns
    -------
    int
        The command's status, or 2, 1, 130 as in the module's table.
    """
    debug = debug or debug_enabled()
    try:
        return command()
    except StudyError as exc:
        caught, status, line = exc, EXIT_BAD_INPUT, f"{prog}: error: {one_line(exc)}"
    except ToolError as exc:
        hint = "" if debug else f" (for the traceback: {DEBUG_ENV}=1)"
        caught, status, line = exc, EXIT_TOOL, f"{prog}: failed: {one_line(exc)}{hint}"
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `... --json | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except MemoryError as exc:
        caught, status, line = exc, EXIT_TOOL, f"{prog}: failed: out of memory; shorten --horizon or the campaign"
    except Exception as exc:  # a bug: one line and the way to see it, not a raw traceback
        hint = "" if debug else f"; rerun with {DEBUG_ENV}=1 for the traceback and report it"
        caught, status, line = exc, EXIT_TOOL, f"{prog}: internal error: {type(exc).__name__}: {one_line(exc)}{hint}"
    if debug:
        traceback.print_exception(type(caught), caught, caught.__traceback__, file=sys.stderr)
    print(line, file=sys.stderr)
    return status
