"""What every command says on the terminal: one error line and an exit status, notes, and
progress bars. Shared by the commands of every stage (cli.py, render, export, bench), so
none borrows another's.

An SphsimError becomes one line, `sphsim: error: <message>`, and its exit status
(errors.py); Ctrl-C in a command becomes `sphsim: interrupted` and status 130.
"""

from __future__ import annotations

import functools
import os
import sys

import click

from .errors import SphsimError

# every command takes -h as well as --help, also when it runs on its own (click keeps the
# help option of a command's first context: without this a command invoked alone first
# lost -h for good)
HELP = {"help_option_names": ["-h", "--help"]}
SILENT = False  # an MPI rank other than 0: rank 0 prints the one error line (cli.run)


def fail(e: SphsimError, hard: bool = False) -> None:
    """One line on stderr and the error's exit status; hard: leave without the
    interpreter's clean-up (os._exit, after flushing), for a run whose HDF5 file could
    not be closed, as HDF5's own clean-up at exit then crashes (cli.run)."""
    if not SILENT:
        click.echo(f"sphsim: error: {e}", err=True)
    if hard:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(e.exit_code)
    sys.exit(e.exit_code)


def friendly(command):
    """Decorator for a command: an SphsimError becomes one line and its exit status, Ctrl-C
    `sphsim: interrupted` and 130; never a traceback."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except SphsimError as e:
            fail(e)
        except MemoryError:
            # (after the size check: other processes took the memory, or the estimate fell short)
            from .errors import InputError

            fail(InputError("out of memory: the scene needs more memory than this machine has "
                            "free; use a coarser fluid.spacing or smaller blocks and emitters"))
        except KeyboardInterrupt:
            click.echo("sphsim: interrupted", err=True)
            sys.exit(130)

    return wrapper


def shown(text) -> str:
    """Text from a file or the user as a terminal shows it safely: as it is when printable,
    else quoted with escapes (repr), so an escape sequence in a scene's name cannot move the
    cursor, recolour the terminal or hide a line."""
    text = str(text)
    return text if text.isprintable() else repr(text)


def require(module: str, extra: str, what: str) -> None:
    """An InputError naming the pip extra to install when an optional module is missing
    (pyproject's optional-dependencies: render, plot)."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        from .errors import InputError

        raise InputError(f"{what} needs {module}, which is not installed: "
                         f"pip install 'sphsim[{extra}]'")


def note(message: str) -> None:
    click.echo(f"sphsim: note: {message}", err=True)


LINE_EVERY = 5.0  # s between progress lines when stderr is not a terminal


def progress_bar(items, enabled: bool, desc: str, unit: str = "frame"):
    """A progress bar over items on stderr (tqdm), gone when done; when stderr is not a
    terminal (a log, a pipe), a plain line every LINE_EVERY seconds instead of a bar's
    carriage-return updates."""
    try:
        tty = sys.stderr.isatty()
    except (AttributeError, ValueError):
        tty = False
    if enabled and not tty:
        return _lines(list(items), desc, unit)
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit=unit, disable=not enabled, file=sys.stderr, leave=False)


def _lines(items, desc: str, unit: str):
    import time

    last = time.perf_counter()
    for i, item in enumerate(items):
        now = time.perf_counter()
        if now - last >= LINE_EVERY:
            last = now
            click.echo(f"{desc}: {i} of {len(items)} {unit}s", err=True)
        yield item


def human_bytes(n: float) -> str:
    """A byte count as people read it: 512 B, 1.5 KB, 3.2 GB (powers of 1024)."""
    for unit in ("B", "KB", "MB", "GB", "TB"):
        if n < 1024 or unit == "TB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} TB"
