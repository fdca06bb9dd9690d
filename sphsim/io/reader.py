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
        except (OSError, KeyError, ValueError, TypeError, RuntimeError) as e:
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

        _refuse_links(f, self.path)
        self.scene_text = _text(f["scene"][()]) if "scene" in f else ""
        self.overrides = json.loads(_text(f["overrides"][()])) if "overrides" in f else []
        self.history = _history(f)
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
        for name in self.fields:
            _check_field(particles[name], name, self.dim, self.path)
        self._read_frame_table(min(particles[name].shape[0] for name in self.fields))
        _check_size(f, self.path, self.fields, self.offsets, self.counts)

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
        """Per-frame arrays, checked (frame k's rows follow frame k-1's, counts are not
        negative, times finite and not decreasing: a damaged table names its first bad
        frames), then cut to the complete frames whose rows are all present (a run killed
        while writing a frame leaves it incomplete)."""
        frames = self._file["frames"]
        names = ("time", "step", "wall", "offset", "count")
        for name in names:
            ds = frames[name]
            if ds.ndim != 1 or ds.dtype.kind not in "iuf":
                raise InputError(f"{self.path} is damaged: /frames/{name} is not a list of "
                                 f"numbers ({ds.dtype}, shape {ds.shape})")
        n = min(frames[name].shape[0] for name in names)
        table = {name: np.asarray(frames[name][:n], dtype=np.float64) for name in names}
        off, cnt, t = table["offset"], table["count"], table["time"]
        bad = ~(np.isfinite(off) & np.isfinite(cnt) & (cnt >= 0) & (off >= 0) & (cnt < 2**40)
                & (off < 2**50) & np.isfinite(t))
        ends = np.concatenate([[0.0], (off + cnt)[:-1]])
        bad |= off != ends
        bad[1:] |= t[1:] < t[:-1]
        if bad.any():
            ks = np.flatnonzero(bad)
            shown = ", ".join(f"{k} (time {float(t[k])!r}, offset {off[k]:.0f}, count {cnt[k]:.0f})"
                              for k in ks[:3]) + (" ..." if len(ks) > 3 else "")
            raise InputError(f"{self.path} is damaged: its frame table (/frames) has "
                             f"{len(ks)} bad frame{'s' if len(ks) > 1 else ''}: {shown}; a "
                             "frame's rows follow the one before, counts are 0 or more and "
                             "times finite and in order (docs/output-format.md)")
        present = off + cnt <= rows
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
    def killed(self) -> bool:
        """True for a file whose status reads "running" that no process writes any more
        (its writer was killed: a run holds a lock on its file, files.FileLock)."""
        from .files import is_locked

        return self.status_state == "running" and not is_locked(self.path)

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

    def frame(self, k: int, fields=None, order: str = "stored") -> dict:
        """Particle fields of frame k as numpy arrays, in the dtype stored: by default
        every field the file stores (Run.fields), else the names given.

        position (n, dim) m, velocity (n, dim) m/s, density (n,) kg/m^dim,
        pressure (n,) Pa, id (n,) int64.

        order: "stored" gives the rows as written, in the solver's order at that step
        (it sorts particles by grid cell, so a row is not the same particle from frame to
        frame); "id" sorts them by particle id (the file must store id), so row i of
        every frame of a run without emitters is particle i.
        """
        self.check_frame(k)
        fields = self.fields if fields is None else tuple(fields)
        if order not in ("stored", "id"):
            raise InputError(f"order={order!r}: use 'stored' or 'id'")
        wanted = fields + (("id",) if order == "id" and "id" not in fields else ())
        for name in wanted:
            if name not in self.fields:
                raise InputError(
                    f"{self.path} has no '{name}' field (it stores "
                    f"{', '.join(self.fields)}; see output.fields in the scene)"
                )
        start = int(self.offsets[k])
        stop = start + int(self.counts[k])
        try:
            data = {name: self._file["particles"][name][start:stop] for name in wanted}
        except (OSError, KeyError, ValueError) as e:
            raise InputError(
                f"{self.path} is damaged: cannot read frame {k}: {_reason(e)}") from None
        if order == "id":
            by_id = np.argsort(data["id"], kind="stable")
            data = {name: data[name][by_id] for name in fields}
        return data

    def trajectory(self, ids, field: str = "position", frames=None) -> np.ndarray:
        """One field of the particles `ids` (an int or a list) over frames (default all):
        an array (n_frames, len(ids), ...) with NaN where a particle is not in a frame
        (not yet emitted). E.g. run.trajectory(0)[:, 0] is particle 0's position at each
        frame, in m (times: run.times)."""
        single = np.ndim(ids) == 0
        want = np.atleast_1d(np.asarray(ids, dtype=np.int64))
        frames = list(range(self.n_frames)) if frames is None else list(frames)
        rows = []
        for k in frames:
            data = self.frame(k, fields=(field, "id") if field != "id" else ("id",))
            values = np.asarray(data[field], dtype=np.float64)
            out = np.full((len(want),) + values.shape[1:], np.nan)
            order = np.argsort(data["id"])
            found = np.searchsorted(data["id"], want, sorter=order)
            found = np.minimum(found, max(len(order) - 1, 0))
            hit = (len(order) > 0) & (data["id"][order[found]] == want) if len(order) else \
                np.zeros(len(want), bool)
            out[hit] = values[order[found[hit]]]
            rows.append(out[0] if single else out)
        return np.array(rows)

    def nearest_frame(self, t: float) -> int:
        """Index of the frame whose scene time is nearest t (s)."""
        self.check_frame(0)
        return int(np.argmin(np.abs(self.times - t)))

    def select_frames(self, spec: str | None = None, every: int = 1) -> list[int]:
        """Frame indices named by spec (see parse_frames), then every N-th."""
        if every < 1:
            raise InputError(f"--every must be 1 or more, not {every}")
        return parse_frames(spec, self.n_frames)[::every]

    # -- probes --------------------------------------------------------------

    def probes(self) -> dict:
        """The samples of the scene's probes, gauges and forces (empty for a file without
        them): {"time": (k,) s, "step": (k,), "items": {name: {"data": (k,) or (k, dim),
        "kind", "field", "unit", and the positions (m) the writer stored}}}, the samples
        of every item cut to the rows that all of them hold (a run killed mid-write)."""
        f = self._file
        if "probes" not in f:
            return dict(time=np.zeros(0), step=np.zeros(0, np.int64), items={})
        try:
            g = f["probes"]
            names = [k for k in g if k not in ("time", "step")]
            k = min([g[name].shape[0] for name in ["time", "step"] + names])
            items = {}
            for name in names:
                ds = g[name]
                items[name] = dict({a: _plain(v) for a, v in ds.attrs.items()},
                                   data=np.asarray(ds[:k], np.float64))
            return dict(time=np.asarray(g["time"][:k], np.float64),
                        step=np.asarray(g["step"][:k], np.int64), items=items)
        except (OSError, KeyError, ValueError) as e:
            raise InputError(f"{self.path} is damaged: cannot read /probes: {_reason(e)}") from None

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


def _refuse_links(f, path: Path) -> None:
    """A run file is self-contained: refuse external links, virtual datasets and datasets
    stored in other files, which would make sphsim read files the user did not name."""
    import h5py

    found = []

    def visit(name, link):
        if isinstance(link, h5py.ExternalLink):
            found.append(f"/{name} is an external link to {link.filename}:{link.path}")
        elif isinstance(link, h5py.HardLink):
            obj = f.get(name)
            if isinstance(obj, h5py.Dataset) and (obj.is_virtual or obj.external):
                found.append(f"/{name} is stored in other files")
        return None

    f.visititems_links(visit)
    if found:
        raise InputError(f"{path} is not a self-contained sphsim file: {found[0]}; sphsim "
                         "reads only the file it is given")


def _history(f) -> list:
    if "history" not in f:
        return []
    try:
        return json.loads(_text(f["history"][()]).strip() or "[]")
    except ValueError:
        return []


def _check_field(ds, name: str, dim: int, path: Path) -> None:
    """A particle dataset of the shape and kind the format gives it (docs/output-format.md)."""
    vector = name in ("position", "velocity")
    shape_ok = ds.ndim == 2 and ds.shape[1] == dim if vector else ds.ndim == 1
    kind_ok = ds.dtype.kind in ("iu" if name == "id" else "f")
    if not (shape_ok and kind_ok):
        want = f"(rows, {dim}) floats" if vector else ("(rows,) integers" if name == "id"
                                                        else "(rows,) floats")
        raise InputError(f"{path} is damaged: /particles/{name} holds {ds.dtype} of shape "
                         f"{ds.shape}, not {want}")


def _check_size(f, path: Path, fields, offsets, counts) -> None:
    """The file must hold every byte its complete frames need: a run killed while writing
    leaves a superblock whose end-of-file is short, so HDF5's own check misses a file cut
    short after such a run, and a read of the missing part fails or, in SWMR mode, may
    retry without end. Every chunk of the frames' rows must end within the real size."""
    size = path.stat().st_size
    rows = int(offsets[-1] + counts[-1]) if len(offsets) else 0
    ends = offsets + counts
    for name in fields:
        ds = f["particles"][name]
        if not rows:
            continue
        if ds.chunks is None:
            at = ds.id.get_offset()
            if at is not None and at + ds.id.get_storage_size() > size:
                _truncated(path, size, 0, at + ds.id.get_storage_size())
            continue
        limit = [None, 0]

        def chunk(info):
            if info.chunk_offset[0] < rows and info.byte_offset + info.size > size:
                if limit[0] is None or info.chunk_offset[0] < limit[0]:
                    limit[0] = info.chunk_offset[0]
                limit[1] = max(limit[1], info.byte_offset + info.size)

        try:
            ds.id.chunk_iter(chunk)
        except (OSError, RuntimeError) as e:  # the chunk index itself lies past the end
            raise InputError(f"{path} is truncated or damaged: the index of /particles/{name} "
                             f"cannot be read ({_reason(e)}); the file is {size:,} bytes") from None
        if limit[0] is not None:
            _truncated(path, size, int(np.searchsorted(ends, limit[0], side="right")), limit[1])


def _truncated(path: Path, size: int, frame: int, need: int):
    raise InputError(f"{path} is truncated: it is {size:,} bytes but its frames from {frame} on "
                     f"need {need:,} (a copy cut short?); the file cannot be read as it is")


def _reason(e: BaseException) -> str:
    text = str(e).strip() or type(e).__name__
    return text.split("\n")[0]


def _open_hdf5(path: Path):
    """h5py.File opened read-only, or an InputError.

    A finished file is opened plainly: HDF5 then checks it is complete, while a SWMR
    reader skips that check and, on a file cut short, may retry a read without end. A
    file still marked as open for writing is one of two kinds: a run in progress (its
    writer holds the file's lock: files.FileLock), opened in SWMR mode; or one whose
    writer was killed, whose marks sphsim clears (clear_write_marks, as `h5clear -s`
    does) so that it opens plainly, here and in every other HDF5 tool.
    """
    import h5py

    from .files import kind_of

    kind = kind_of(path)
    if kind is None:
        raise InputError(f"{path} does not exist")
    if kind == "a folder":
        raise InputError(f"{path} is a folder, not a sphsim output file")
    if kind not in ("file", "a symbolic link") or not path.is_file():
        raise InputError(f"{path} is {kind}, not a sphsim output file")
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
    if not _being_written(path) and clear_write_marks(path):
        try:
            return h5py.File(path, "r")
        except OSError as e:
            raise InputError(_damaged(path, e)) from None
    try:
        return h5py.File(path, "r", swmr=True)
    except OSError as e:
        raise InputError(
            f"{path} is marked as open for writing and cannot be read while it is ({_reason(e)}); "
            f"if no run is writing it any more, 'sphsim repair {path}' clears the mark"
        ) from None


def _being_written(path: Path) -> bool:
    """A live writer: one holding the run's lock, or (files of sphsim before the lock) a
    live process on this machine named by the status."""
    from .files import is_locked

    if is_locked(path):
        return True
    import h5py

    try:
        with h5py.File(path, "r", swmr=True) as f:
            message = json.loads(_text(f["status"][()]).strip()).get("message", "")
    except Exception:  # noqa: BLE001 - no readable status: nothing names a writer
        return False
    from .files import live_writer

    return live_writer(message) is not None


def _lookup3(data: bytes, initval: int = 0) -> int:
    """Bob Jenkins' lookup3 hashlittle, HDF5's checksum of its metadata (H5_checksum_lookup3)."""
    M = 0xFFFFFFFF

    def rot(x, k):
        return ((x << k) | (x >> (32 - k))) & M

    length = len(data)
    a = b = c = (0xDEADBEEF + length + initval) & M
    i = 0
    while length > 12:
        a = (a + int.from_bytes(data[i:i + 4], "little")) & M
        b = (b + int.from_bytes(data[i + 4:i + 8], "little")) & M
        c = (c + int.from_bytes(data[i + 8:i + 12], "little")) & M
        a = (a - c) & M; a ^= rot(c, 4); c = (c + b) & M  # noqa: E702 - lookup3's mix, as written
        b = (b - a) & M; b ^= rot(a, 6); a = (a + c) & M  # noqa: E702
        c = (c - b) & M; c ^= rot(b, 8); b = (b + a) & M  # noqa: E702
        a = (a - c) & M; a ^= rot(c, 16); c = (c + b) & M  # noqa: E702
        b = (b - a) & M; b ^= rot(a, 19); a = (a + c) & M  # noqa: E702
        c = (c - b) & M; c ^= rot(b, 4); b = (b + a) & M  # noqa: E702
        length -= 12
        i += 12
    if length == 0:
        return c
    tail = data[i:i + length] + bytes(12 - length)
    a = (a + int.from_bytes(tail[0:4], "little")) & M
    b = (b + int.from_bytes(tail[4:8], "little")) & M
    c = (c + int.from_bytes(tail[8:12], "little")) & M
    c ^= b; c = (c - rot(b, 14)) & M  # noqa: E702 - lookup3's final, as written
    a ^= c; a = (a - rot(c, 11)) & M  # noqa: E702
    b ^= a; b = (b - rot(a, 25)) & M  # noqa: E702
    c ^= b; c = (c - rot(b, 16)) & M  # noqa: E702
    a ^= c; a = (a - rot(c, 4)) & M  # noqa: E702
    b ^= a; b = (b - rot(a, 14)) & M  # noqa: E702
    c ^= b; c = (c - rot(b, 24)) & M  # noqa: E702
    return c


def clear_write_marks(path: Path) -> bool:
    """Clear the marks a killed SWMR writer leaves in the superblock (version 2 or 3): the
    file-consistency flags, and an end-of-file address short of the data written (raised to
    the file's real size), as `h5clear -s --increment` does; the superblock's checksum is
    recomputed. Then every HDF5 reader opens the file plainly. Returns False (and changes
    nothing) when the file is not such a file or cannot be written."""
    try:
        with open(path, "r+b") as fh:
            head = bytearray(fh.read(48))
            if len(head) < 48 or head[:8] != b"\x89HDF\r\n\x1a\n" or head[8] not in (2, 3) \
                    or head[9] != 8 or _lookup3(bytes(head[:44])) != int.from_bytes(head[44:48], "little"):
                return False
            size = path.stat().st_size
            eof = int.from_bytes(head[28:36], "little")
            base = int.from_bytes(head[12:20], "little")
            head[11] = 0
            head[28:36] = max(eof, size - base).to_bytes(8, "little")
            head[44:48] = _lookup3(bytes(head[:44])).to_bytes(4, "little")
            fh.seek(0)
            fh.write(bytes(head))
        return True
    except OSError:
        return False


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
    "0..100:5". Example: "0..10,20,30..:10". A range is cut to the run as a Python
    slice is (0..100 of a 76-frame run is 0..75); a single frame must be in it.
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
        if start > last:
            raise InputError(f"frame {start} is outside the run: it has {last + 1} frames (0..{last})")
        return range(start, stop + 1, step)
    m = _RANGE.match(body)
    if not m:
        raise bad
    start = int(m.group(1)) if m.group(1) else 0
    stop = int(m.group(2)) if m.group(2) else last
    if start > stop:
        raise InputError(f"frame range {body!r} is empty: its start is after its end")
    # a range is cut to the run like a Python slice: 0..100:5 of a 76-frame run is 0..75:5
    if start > last:
        raise InputError(f"frame range {body!r} selects no frame: the run has {last + 1} frames "
                         f"(0..{last})")
    stop = min(stop, last)
    return range(start, stop + 1, step)
