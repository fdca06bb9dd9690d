"""Errors that sphsim reports to the user as one clear message (no traceback).

Exit statuses used by the command line:
  2  bad input (scene, flag, or file given by the user)   -> InputError
  3  the run went unstable (stability watch stopped it)   -> UnstableError
  4  the run could not write its output (disk full, I/O)  -> OutputError
  130 interrupted by Ctrl-C
"""


import re

# the line boundaries str.splitlines() knows, and the spaces around them
_BREAKS = re.compile(r"[ \t]*[\n\r\v\f\x1c\x1d\x1e\x85\u2028\u2029]+[ \t]*")


class SphsimError(Exception):
    """Base class: an error with a message meant for the user.

    The message is kept to one line: a line break in it (from a library's message,
    such as HDF5's on a full disk) becomes a space. Names and values the user wrote
    are quoted where they hold one (scene._shown), so nothing they wrote is lost."""

    exit_code = 1

    def __init__(self, message: str = "", *rest) -> None:
        super().__init__(_BREAKS.sub(" ", str(message)).strip(), *rest)


class InputError(SphsimError):
    """Bad input from the user: a scene, a flag, or a file. Exit status 2."""

    exit_code = 2


class SceneError(InputError):
    """A scene file that cannot be loaded or validated."""


class UnstableError(SphsimError):
    """The stability watch stopped the run. Exit status 3."""

    exit_code = 3


class OutputError(SphsimError):
    """Writing the output failed (disk full, unwritable). Exit status 4."""

    exit_code = 4
