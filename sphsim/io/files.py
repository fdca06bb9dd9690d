"""Writing output files safely: a folder that can take a new file, and files that appear
under their name only once complete (render's movies and pictures, export's VTK files)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from ..errors import InputError


def check_folder(folder: Path) -> None:
    """Create folder (and parents) if needed and check a new file can be made in it."""
    if folder.exists() and not folder.is_dir():
        raise InputError(f"cannot write into {folder}: it is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".sphsim-write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise InputError(f"cannot write into folder {folder}: {e.strerror or e}") from None


def write_atomically(path: Path, write) -> None:
    """Call write(temp_path) on a temporary file next to path, then rename it to path.

    On any error or Ctrl-C the temporary file is removed, so no partial
    output is ever left under the final name.
    """
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.",
                               suffix=f".partial{path.suffix}")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; give it normal rights
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask
