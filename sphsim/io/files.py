"""Who may write what: the one rule for every file sphsim writes (run's HDF5 file and its
XDMF sidecar, render's movies and pictures, export's VTK files), the lock a run holds on
its file, and files that appear under their name only once complete.

The rule (docs/output-format.md, "Where output goes"), checked before any work:
  - an existing file is replaced only with --overwrite;
  - a path that is a symbolic link, a device, a FIFO, a socket or a folder is never
    replaced, with or without --overwrite (sphsim replaces regular files only, and never
    writes through a link into what it points to);
  - a run's file is held for the whole run (an exclusive lock on it): a second writer,
    --overwrite or --resume, is refused while the first runs.
"""

from __future__ import annotations

import errno
import re
import socket
import fcntl
import os
import stat
import struct
import tempfile
from pathlib import Path

from ..errors import InputError


def kind_of(path: Path) -> str | None:
    """What is at path without following a link: None (nothing), 'file', or the words for
    anything else ('a symbolic link', 'a folder', 'a device', 'a FIFO', 'a socket')."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return None
    except OSError as e:
        raise InputError(f"cannot use {path}: {e.strerror or e}") from None
    if stat.S_ISREG(mode):
        return "file"
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    return "a socket" if stat.S_ISSOCK(mode) else "not a regular file"


def check_target(path: Path, overwrite: bool, what: str = "output", hint: str = "") -> bool:
    """The rule for one file sphsim is about to write; True when it exists (and may be
    replaced). hint: what else the user may do, added to the 'already exists' message."""
    kind = kind_of(path)
    if kind is None:
        return False
    if kind != "file":
        raise InputError(f"{what} {path} is {kind}, not a regular file; sphsim replaces only "
                         "regular files (and never writes through a link): give another path")
    if not overwrite:
        raise InputError(f"{what} {path} already exists; pass --overwrite to replace it"
                         + (f", {hint}" if hint else ""))
    return True


def check_folder(folder: Path) -> None:
    """Create folder (and parents) if needed and check a new file can be made in it."""
    kind = kind_of(folder)
    if kind == "file":
        raise InputError(f"cannot write into {folder}: it is a file, not a folder")
    if kind not in (None, "a folder"):
        raise InputError(f"cannot write into {folder}: it is {kind}, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".sphsim-write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise InputError(f"cannot write into folder {folder}: {e.strerror or e}") from None


def write_atomically(path: Path, write) -> None:
    """Call write(temp_path) on a temporary file next to path, then rename it to path.

    On any error or Ctrl-C the temporary file is removed, so no partial output is ever
    left under the final name; the rename replaces a link itself, never its target.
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


# -- the lock a run holds on its file --------------------------------------------------
# An open-file-description lock (Linux F_OFD_SETLK): it belongs to our own descriptor, so
# HDF5 opening and closing the same file in this process (it uses flock, a separate kind
# of lock) neither conflicts with it nor releases it, and the kernel drops it when the
# process dies, so a killed run's file is free again. Elsewhere: a POSIX lock (lockf).
_OFD = hasattr(fcntl, "F_OFD_SETLK")
_FLOCK = "hhqqi4x"  # struct flock: type, whence, start, len, pid


def _lock_call(fd: int, cmd_ofd: int, cmd_posix: int, kind: int) -> bytes:
    arg = struct.pack(_FLOCK, kind, os.SEEK_SET, 0, 0, 0)
    return fcntl.fcntl(fd, cmd_ofd if _OFD else cmd_posix, arg)


class FileLock:
    """An exclusive lock on a run file, held from creation (or resume) to the end."""

    def __init__(self, path: Path):
        self.fd = os.open(path, os.O_RDWR | getattr(os, "O_CLOEXEC", 0))
        try:
            _lock_call(self.fd, getattr(fcntl, "F_OFD_SETLK", 0), fcntl.F_SETLK, fcntl.F_WRLCK)
        except OSError as e:
            os.close(self.fd)
            self.fd = None
            if e.errno in (errno.EACCES, errno.EAGAIN):
                raise Busy(path) from None
            raise

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # (closing the descriptor drops its lock)
            self.fd = None


class Busy(Exception):
    """The file is locked by another writer."""


def is_locked(path: Path) -> bool:
    """True while another process (or another descriptor of this one) holds a run's lock
    on the file at path."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        return False
    try:
        got = _lock_call(fd, getattr(fcntl, "F_OFD_GETLK", 0), fcntl.F_GETLK, fcntl.F_WRLCK)
        return struct.unpack(_FLOCK, got)[0] != fcntl.F_UNLCK
    except OSError:
        return False
    finally:
        os.close(fd)


def live_writer(message: str) -> int | None:
    """The pid of a process on this machine that is still writing a "running" file
    (its status message is writer_tag()), or None."""
    m = re.search(r"pid (\d+) on (\S+)", message)
    if not m or m.group(2) != socket.gethostname() or int(m.group(1)) == os.getpid():
        return None
    pid = int(m.group(1))
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        return pid
    try:  # a killed process not yet reaped by its parent is a zombie: it writes nothing
        if Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
            return None
    except (OSError, IndexError):
        pass
    return pid


def scene_output_path(scene) -> Path:
    """Where a scene's output.path writes, by the rule for paths written in a scene (a
    file someone else may have written): relative to the working folder and inside it,
    with no symbolic link on the way. A path given on the command line (--out) may go
    anywhere: that choice is the user's own."""
    text = scene["output.path"]
    p = Path(text)
    here = Path.cwd().resolve()
    why = ""
    if p.is_absolute():
        why = "is absolute"
    elif ".." in p.parts and not (here / p).resolve().is_relative_to(here):
        why = "leaves it (..)"
    else:
        walked = here
        for part in p.parts[:-1]:
            walked = walked / part
            if walked.is_symlink():
                why = f"goes through the symbolic link {walked.relative_to(here)}"
                break
    if why:
        raise InputError(f"{scene.source}: [output] path {text!r} {why}; a scene's output.path "
                         f"writes only inside the working folder ({here}), so that a scene file "
                         f"cannot write elsewhere: give the path on the command line instead, "
                         f"--out {text}")
    return p
