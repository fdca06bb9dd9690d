"""Errors that sphsim reports to the user as one clear message (no traceback).

Exit statuses used by the command line:
  2  bad input (scene, flag, or file given by the user)   -> InputError
  3  the run went unstable (stability watch stopped it)   -> UnstableError
  4  the run could not write its output (disk full, I/O)  -> OutputError
  130 interrupted by Ctrl-C
"""


class SphsimError(Exception):
    """Base class: an error with a message meant for the user."""

    exit_code = 1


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
