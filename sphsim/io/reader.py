"""Read side of the sphsim HDF5 output format (see docs/output-format.md).

    with open_run("out.h5") as run:
        print(run.dim, run.n_frames, run.times[-1])
        data = run.frame(3, fields=("position", "velocity"))

Every problem with the file (missing, not HDF5, not sphsim, damaged) is
raised as an InputError with one message naming what is wrong.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np

from ..errors import InputError

SUPPORTED_FORMAT_VERSIONS = (1,)
PARTICLE_FIELDS = ("position", "velocity", "density", "pressure", "id")


def _text(value) -> str:
    """An HDF5 string or fixed-length bytes value as str (NUL padding removed)."""
    if isinstance(value, np.ndarray):
        value = value[()]
    if isinstance(value, (bytes, np.bytes_)):
        value = bytes(value).rstrip(b"\x00").decode("utf-8", errors="replace")
    return str(value)


def _plain(value):
    """An HDF5 attribute value as a plain Python value."""
    if isinstance(value, (bytes, np.bytes_)):
        return _text(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


class Run:
    """An open sphsim output file.

    Attributes (all read once, when the file is opened):
      path: Path of the file
      dim: 2 or 3
      n_frames: number of complete frames
      times, steps, walls, offsets, counts: per-frame arrays (length n_frames);
        times in s (scene time), walls in s (wall clock since the run started)
      attrs: dict of the root attributes
      parameters: dict of every resolved parameter, keys "table.key"
      scene_text: the scene TOML as given
      status: dict {"state", "message", "step", "time", "failed_frame"}
      domain_lo, domain_hi: (dim,) float64, m
      obstacles: (n, 2, dim) float64, m; [k, 0] low corner, [k, 1] high corner
      fields: names of the particle fields stored in this file
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._file = _open_hdf5(self.path)
        try:
            self._read_metadata()
        except InputError:
            self.close()
            raise
        except (OSError, KeyError, ValueError, TypeError) as e:
            self.close()
            raise InputError(f"{self.path} is damaged or incomplete: {_reason(e)}") from None

    # -- opening -----------------------------------------------------------

    def _read_metadata(self) -> None:
        f = self._file
        self.attrs = {k: _plain(v) for k, v in f.attrs.items()}
        if "format" not in self.attrs:
            raise InputError(
                f"{self.path} is an HDF5 file but was not written by sphsim "
                "(no 'format' attribute)"
            )
        if self.attrs["format"] != "sphsim":
            raise InputError(
                f"{self.path} is an HDF5 file but was not written by sphsim "
                f"(format is {self.attrs['format']!r}, not 'sphsim')"
            )
        version = self.attrs.get("format_version")
        if version not in SUPPORTED_FORMAT_VERSIONS:
            supported = ", ".join(map(str, SUPPORTED_FORMAT_VERSIONS))
            raise InputError(
                f"{self.path} has sphsim format_version {version}; this sphsim "
                f"reads format_version {supported}: use the sphsim that wrote it, "
                "or upgrade"
            )
        self.dim = int(self.attrs["dim"])
        if self.dim not in (2, 3):
            raise InputError(f"{self.path} has dim = {self.dim}; expected 2 or 3")

        self.scene_text = _text(f["scene"][()]) if "scene" in f else ""
        self.parameters = json.loads(_text(f["parameters"][()])) if "parameters" in f else {}
        self.status = self._read_status()
        self.domain_lo = np.asarray(f["domain/lo"][()], dtype=np.float64)
        self.domain_hi = np.asarray(f["domain/hi"][()], dtype=np.float64)
        if "obstacles" in f:
            obstacles = np.asarray(f["obstacles"][()], dtype=np.float64)
            self.obstacles = obstacles.reshape(-1, 2, self.dim)
        else:
            self.obstacles = np.zeros((0, 2, self.dim))

        particles = f["particles"]
        self.fields = tuple(name for name in PARTICLE_FIELDS if name in particles)
        if "position" not in self.fields:
            raise InputError(f"{self.path} has no /particles/position dataset")
        self._read_frame_table(min(particles[name].shape[0] for name in self.fields))

    def _read_status(self) -> dict:
        status = {"state": "unknown", "message": "", "step": -1, "time": float("nan"),
                  "failed_frame": -1}
        if "status" in self._file:
            text = _text(self._file["status"][()]).strip()
            try:
                status.update(json.loads(text))
            except json.JSONDecodeError:
                status["message"] = f"unreadable status: {text[:80]!r}"
        return status

    def _read_frame_table(self, rows: int) -> None:
        """Per-frame arrays, cut to the complete frames whose rows are all present."""
        frames = self._file["frames"]
        names = ("time", "step", "wall", "offset", "count")
        n = min(frames[name].shape[0] for name in names)
        table = {name: frames[name][:n] for name in names}
        present = table["offset"] + table["count"] <= rows
        if not present.all():
            n = int(np.argmin(present))
        self.n_frames = n
        self.times = np.asarray(table["time"][:n], dtype=np.float64)
        self.steps = np.asarray(table["step"][:n], dtype=np.int64)
        self.walls = np.asarray(table["wall"][:n], dtype=np.float64)
        self.offsets = np.asarray(table["offset"][:n], dtype=np.int64)
        self.counts = np.asarray(table["count"][:n], dtype=np.int64)
        # a pressure-solving scheme's per-frame figures (empty for other runs and old files)
        self.solver = {name: np.asarray(frames[name][:n], dtype=np.float64) for name in
                       ("iterations", "divergence_iterations", "density_error",
                        "divergence_error") if name in frames}

    # -- status ------------------------------------------------------------

    @property
    def status_state(self) -> str:
        """The raw status state: running, complete, unstable, interrupted, error.

        A file that reads "running" was either still being written when it was
        opened, or left behind by a process that was killed (interrupted); the
        file itself cannot tell these apart, so callers decide.
        """
        return str(self.status.get("state", "unknown"))

    @property
    def finished(self) -> bool:
        """True when the run completed normally."""
        return self.status_state == "complete"

    # -- convenience attributes --------------------------------------------

    @property
    def particle_radius(self) -> float:
        """m; half the initial particle spacing."""
        if "particle_radius" in self.attrs:
            return float(self.attrs["particle_radius"])
        return 0.5 * float(self.attrs["spacing"])

    @property
    def particle_volume(self) -> float:
        """m^dim per particle: mass / rest_density, else spacing^dim."""
        mass, rho = self.attrs.get("mass"), self.attrs.get("rest_density")
        if mass and rho and mass > 0 and rho > 0:
            return float(mass) / float(rho)
        return float(self.attrs.get("spacing", 2.0 * self.particle_radius)) ** self.dim

    @property
    def smoothing_length(self) -> float:
        """m; kernel support radius h."""
        if "smoothing_length" in self.attrs:
            return float(self.attrs["smoothing_length"])
        return 4.0 * self.particle_radius

    @property
    def gravity(self) -> np.ndarray | None:
        """Gravity vector (dim,) in m/s^2 from parameter "gravity.g", or None."""
        g = self.parameters.get("gravity.g")
        try:
            g = np.asarray(g, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            return None
        if g.size != self.dim or not np.all(np.isfinite(g)) or not np.any(g):
            return None
        return g

    # -- frames ------------------------------------------------------------

    def check_frame(self, k: int) -> int:
        """k if it names a complete frame, else an InputError."""
        if self.n_frames == 0:
            raise InputError(f"{self.path} has no complete frames yet")
        if not 0 <= k < self.n_frames:
            raise InputError(
                f"frame {k} is outside the run: it has {self.n_frames} frames "
                f"(0..{self.n_frames - 1})"
            )
        return k

    def frame(self, k: int, fields=("position",)) -> dict:
        """Particle fields of frame k as numpy arrays, in the dtype stored.

        position (n, dim) m, velocity (n, dim) m/s, density (n,) kg/m^dim,
        pressure (n,) Pa, id (n,) int64.
        """
        self.check_frame(k)
        for name in fields:
            if name not in self.fields:
                raise InputError(
                    f"{self.path} has no '{name}' field (it stores "
                    f"{', '.join(self.fields)}; see output.fields in the scene)"
                )
        start = int(self.offsets[k])
        stop = start + int(self.counts[k])
        try:
            return {name: self._file["particles"][name][start:stop] for name in fields}
        except (OSError, KeyError, ValueError) as e:
            raise InputError(
                f"{self.path} is damaged: cannot read frame {k}: {_reason(e)}") from None

    def nearest_frame(self, t: float) -> int:
        """Index of the frame whose scene time is nearest t (s)."""
        self.check_frame(0)
        return int(np.argmin(np.abs(self.times - t)))

    def select_frames(self, spec: str | None = None, every: int = 1) -> list[int]:
        """Frame indices named by spec (see parse_frames), then every N-th."""
        if every < 1:
            raise InputError(f"--every must be 1 or more, not {every}")
        return parse_frames(spec, self.n_frames)[::every]

    # -- context manager ---------------------------------------------------

    def close(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass
            self._file = None

    def __enter__(self) -> "Run":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"Run({str(self.path)!r}, dim={self.dim}, n_frames={self.n_frames}, "
                f"state={self.status_state!r})")


def open_run(path: str | os.PathLike) -> Run:
    """Open a sphsim output file for reading (usable as a context manager)."""
    return Run(path)


def _reason(e: BaseException) -> str:
    text = str(e).strip() or type(e).__name__
    return text.split("\n")[0]


def _open_hdf5(path: Path):
    """h5py.File opened read-only, or an InputError.

    A finished file is opened plainly: HDF5 then checks it is complete, while
    a SWMR reader skips that check and can hang on a truncated file. Only a
    file marked as open for writing (a run in progress, or one whose process
    was killed) is opened in SWMR mode, after checking it is not shorter than
    its superblock says.
    """
    import h5py

    if not path.exists():
        raise InputError(f"{path} does not exist")
    if path.is_dir():
        raise InputError(f"{path} is a folder, not a sphsim output file")
    try:
        is_hdf5 = h5py.is_hdf5(path)
    except OSError as e:
        raise InputError(f"cannot read {path}: {_reason(e)}") from None
    if not is_hdf5:
        raise InputError(f"{path} is not an HDF5 file (sphsim output files are HDF5)")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        if "already open for write" not in str(e):
            raise InputError(_damaged(path, e)) from None
    if _shorter_than_stored(path):
        raise InputError(f"{path} is truncated: it is shorter than its HDF5 header says "
                         "(an incomplete copy?)")
    try:
        return h5py.File(path, "r", swmr=True)
    except OSError as e:
        raise InputError(
            f"{path} is marked as open for writing and cannot be read while it is ({_reason(e)}); "
            "if no run is writing it any more, 'h5clear -s' clears the mark"
        ) from None


def _damaged(path: Path, e: OSError) -> str:
    if "truncated file" in str(e):
        return f"{path} is truncated: it is shorter than its HDF5 header says (an incomplete copy?)"
    return f"{path} is damaged: {_reason(e)}"


def _shorter_than_stored(path: Path) -> bool:
    """True if the file is smaller than the end-of-file address in its superblock (v2/v3)."""
    with open(path, "rb") as f:
        head = f.read(48)
    if len(head) < 12 or head[8] not in (2, 3) or head[9] not in (4, 8):
        return False
    size = head[9]
    if len(head) < 12 + 3 * size:
        return True
    base = int.from_bytes(head[12 : 12 + size], "little")
    eof = int.from_bytes(head[12 + 2 * size : 12 + 3 * size], "little")
    return path.stat().st_size < base + eof


_RANGE = re.compile(r"^(\d*)\.\.(\d*)$")


def parse_frames(spec: str | None, n_frames: int) -> list[int]:
    """Frame indices named by a selection, checked against a run of n_frames.

    Accepted (combine with commas): "all" (or None/empty), "7", "0..10"
    (inclusive), "5.." (to the last frame), "..20", any range with a step
    "0..100:5". Example: "0..10,20,30..:10".
    """
    if spec is None or spec.strip().lower() in ("", "all"):
        return list(range(n_frames))
    if n_frames == 0:
        raise InputError("the run has no complete frames yet")
    last = n_frames - 1
    chosen: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        chosen.extend(_parse_frame_part(part, last, spec))
    return list(dict.fromkeys(chosen))


def _parse_frame_part(part: str, last: int, spec: str) -> range:
    bad = InputError(
        f"cannot read frame selection {spec!r}: use e.g. 'all', '7', '0..10', "
        "'0..100:5', '20..' or '1,4,9'"
    )
    body, _, step_text = part.partition(":")
    step = 1
    if step_text:
        if not step_text.isdigit() or int(step_text) < 1:
            raise bad
        step = int(step_text)
    if body.isdigit():
        start = stop = int(body)
    else:
        m = _RANGE.match(body)
        if not m:
            raise bad
        start = int(m.group(1)) if m.group(1) else 0
        stop = int(m.group(2)) if m.group(2) else last
    for k in (start, stop):
        if k > last:
            raise InputError(
                f"frame {k} is outside the run: it has {last + 1} frames (0..{last})"
            )
    if start > stop:
        raise InputError(f"frame range {body!r} is empty: its start is after its end")
    return range(start, stop + 1, step)
