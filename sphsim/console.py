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
        except KeyboardInterrupt:
            click.echo("sphsim: interrupted", err=True)
            sys.exit(130)

    return wrapper


def note(message: str) -> None:
    click.echo(f"sphsim: note: {message}", err=True)


def progress_bar(items, enabled: bool, desc: str, unit: str = "frame"):
    """A progress bar over items on stderr (tqdm), gone when done."""
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit=unit, disable=not enabled, file=sys.stderr, leave=False)
