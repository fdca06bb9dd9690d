"""The version of sphsim (one place: the package, pyproject and the run files read it)."""

__version__ = "0.1.0"
