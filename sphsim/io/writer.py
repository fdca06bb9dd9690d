"""HDF5 writer (format: docs/output-format.md) with SWMR, checkpoints and XDMF.

Every object is created before the run starts; then the file switches to SWMR
mode and only datasets grow, each frame flushed, so a reader can follow the
run and a killed run leaves every frame written so far readable.

After each frame the exact solver state (in solver precision) goes to one of
two checkpoint slots, and then `/checkpoint/current` names that slot, so a
kill at any moment leaves one whole checkpoint for `--resume`.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import re
import socket
from pathlib import Path

import h5py
import numpy as np

from ..version import __version__
from ..errors import InputError, OutputError
from .xdmf import write_xdmf

STATUS_BYTES = 1024
FORMAT_VERSION = 1


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def run_info() -> dict:
    import numba

    return dict(sphsim_version=__version__, numba_version=numba.__version__,
                numpy_version=np.__version__, h5py_version=h5py.__version__,
                python_version=platform.python_version(), cpu=cpu_name(),
                threads=int(numba.get_num_threads()))


def check_output_path(path: str | os.PathLike, overwrite: bool) -> Path:
    """Fail early (before any work) on an output path that cannot be used."""
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"output {p}: the folder {folder} does not exist; create it or give "
                         "another --out path")
    if not os.access(folder, os.W_OK):
        raise InputError(f"output {p}: the folder {folder} is not writable; give another --out path")
    if p.is_dir():
        raise InputError(f"output {p}: is a folder; give a file name such as {p / 'out.h5'}")
    if p.exists() and not overwrite:
        raise InputError(f"output {p} already exists; pass --overwrite to replace it, --resume "
                         f"{p} to continue it, or give another --out path")
    return p


def _fields_shape(name: str, dim: int):
    return (0, dim) if name in ("position", "velocity") else (0,)


def chunk_rows(n: int) -> int:
    """Rows per chunk of the particle datasets: a divisor of the particle count n
    between 8,192 and 65,536 rows where there is one (n itself up to 65,536), so the
    frames of a run whose count stays fixed fill whole chunks and are written
    precompressed (deflate_chunks); otherwise 65,536."""
    n = int(n)
    if n <= 65536:
        return max(n, 256)
    for m in range(2, n // 8192 + 1):
        if n % m == 0 and n // m <= 65536:
            return n // m
    return 65536


def _deflate(level: int):
    """A zlib-format compressor for the HDF5 deflate filter: ISA-L's for levels 1-3
    (about 10x faster than zlib's level 1 on the velocities, about 5 % larger output),
    zlib's otherwise or when isal is not installed. Both release the GIL."""
    if 1 <= level <= 3:
        try:
            from isal import isal_zlib

            return lambda data: isal_zlib.compress(data, level)
        except ImportError:
            pass
    import zlib

    return lambda data: zlib.compress(data, level)


def deflate_chunks(data: np.ndarray, rows: int, compress) -> list[bytes]:
    """data's whole chunks of `rows` rows as the shuffle + deflate filters of HDF5
    store them (shuffle: byte k of every element together, then the deflate stream)."""
    size = data.dtype.itemsize
    out = []
    for a in range(0, data.shape[0], rows):
        b = np.ascontiguousarray(data[a:a + rows]).view(np.uint8).reshape(-1, size)
        out.append(compress(np.ascontiguousarray(b.T).tobytes()))
    return out


_POOL = None


def _pool():
    """Threads for the chunk compression (it releases the GIL)."""
    global _POOL
    if _POOL is None:
        from concurrent.futures import ThreadPoolExecutor

        _POOL = ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1),
                                   thread_name_prefix="sphsim-deflate")
    return _POOL


# per-frame figures of a pressure-solving scheme (Simulation.solver_stats), written before
# /frames/time (which completes a frame)
SOLVER_FRAMES = ("iterations", "divergence_iterations", "density_error", "divergence_error")


class Writer:
    """Writes one run. Use `create` for a new file or `resume` to continue one."""

    def __init__(self, f: h5py.File, path: Path, fields: list[str], precision: str):
        self.f, self.path, self.fields = f, path, fields
        self.close_failed = False  # set by close() when HDF5 could not close the file
        self.out_dtype = np.dtype(precision)
        # the datasets a frame writes, looked up once (h5py lookups are slow); create and
        # resume make the writer once the file holds them
        self._parts = {name: f[f"particles/{name}"] for name in fields}
        # (the solver's per-frame figures: a pressure-solving scheme's runs only)
        self._frames = {name: f[f"frames/{name}"] for name in
                        ("time", "step", "wall", "offset", "count") + SOLVER_FRAMES
                        if name in f["frames"]}
        # (carried: what a scheme keeps over steps, dfsph's; absent in files of other runs)
        self._slots = [{name: f[f"checkpoint/slot{slot}/{name}"]
                        for name in ("pos", "vel", "ids", "meta", "carried")
                        if name in f[f"checkpoint/slot{slot}"]} for slot in (0, 1)]
        self._current = f["checkpoint/current"]
        # fields stored with shuffle + gzip get their whole chunks compressed here, in
        # threads, and written as they are (the same bytes HDF5's filters would store)
        self._gzip = {}
        for name, ds in self._parts.items():
            if ds.compression == "gzip" and ds.shuffle and ds.chunks:
                self._gzip[name] = _deflate(int(ds.compression_opts))
        # what a frame asks of its datasets, read once: each h5py property read is a call
        # into HDF5 (some 30 per frame were a tenth of a frame's time)
        self._rows = {name: (ds.chunks[0] if ds.chunks else 0)
                      for name, ds in self._parts.items()}
        self._dtypes = {name: ds.dtype for name, ds in self._parts.items()}
        self._tails = {name: ds.shape[1:] for name, ds in self._parts.items()}
        fr = self._frames
        # frames in the file, and where the next one's rows go
        self._k = k = fr["time"].shape[0]
        self._off = int(fr["offset"][k - 1] + fr["count"][k - 1]) if k else 0

    # -- opening ------------------------------------------------------------
    @classmethod
    def create(cls, path, sim, overwrite: bool = False) -> "Writer":
        sc = sim.scene
        p = check_output_path(path, overwrite)
        tmp = p.with_name(p.name + ".partial")
        try:
            f = h5py.File(tmp, "w", libver="latest")
        except OSError as e:
            raise InputError(f"output {p}: cannot be created ({e})") from None
        dim = sim.dim
        comp = sc["output.compression"]
        ckw = {} if comp == "none" else ({"compression": "gzip", "compression_opts": sc["output.level"]}
                                         if comp == "gzip" else {"compression": "lzf"})
        rows = chunk_rows(sim.n)
        attrs = dict(format="sphsim", format_version=FORMAT_VERSION, dim=dim,
                     precision=sc["output.precision"], sim_precision=sc["scene.precision"],
                     particle_radius=sc["fluid.particle_radius"], spacing=sc["fluid.spacing"],
                     smoothing_length=sc["fluid.h"], mass=sc["fluid.mass"],
                     rest_density=sc["fluid.rest_density"],
                     created=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                     **run_info())
        f.attrs.update(attrs)
        f.create_dataset("scene", data=sc.text)
        f.create_dataset("parameters", data=json.dumps(sc.resolved(), sort_keys=True))
        f.create_dataset("status", data=np.bytes_(b" " * STATUS_BYTES), dtype=f"S{STATUS_BYTES}")
        f.create_dataset("domain/lo", data=np.asarray(sc["domain.lo"], float))
        f.create_dataset("domain/hi", data=np.asarray(sc["domain.hi"], float))
        f.create_dataset("obstacles", data=np.array([[o["lo"], o["hi"]] for o in sc.obstacles],
                                                    float).reshape(-1, 2, dim))
        solver = SOLVER_FRAMES if sim.solver_stats() is not None else ()
        for name, dt in (("time", "f8"), ("step", "i8"), ("wall", "f8"), ("offset", "i8"),
                         ("count", "i8")) + tuple((s, "f8") for s in solver):
            f.create_dataset(f"frames/{name}", shape=(0,), maxshape=(None,), dtype=dt, chunks=(1024,))
        for name in sc["output.fields"]:
            shape = _fields_shape(name, dim)
            dt = np.int64 if name == "id" else np.dtype(sc["output.precision"])
            f.create_dataset(f"particles/{name}", shape=shape, maxshape=(None,) + shape[1:], dtype=dt,
                             chunks=(rows,) + shape[1:], shuffle=comp != "none", **ckw)
        sdt = sim.dtype
        for slot in (0, 1):
            g = f.create_group(f"checkpoint/slot{slot}")
            g.create_dataset("pos", shape=(dim, 0), maxshape=(dim, None), dtype=sdt, chunks=(dim, 65536))
            g.create_dataset("vel", shape=(dim, 0), maxshape=(dim, None), dtype=sdt, chunks=(dim, 65536))
            g.create_dataset("ids", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(65536,))
            g.create_dataset("meta", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(64,))
            rows = sum(a.shape[0] for a in sim.stepper.carried)
            if rows:
                g.create_dataset("carried", shape=(rows, 0), maxshape=(rows, None), dtype=sdt,
                                 chunks=(rows, 65536))
        f.create_dataset("checkpoint/current", data=np.int64(-1))
        w = cls(f, p, list(sc["output.fields"]), sc["output.precision"])
        w._tmp = tmp
        f.swmr_mode = True
        w.set_status("running", writer_tag())
        # the file gets its real name once it is a valid sphsim file
        os.replace(tmp, p)
        write_xdmf(p, dim, sc["output.fields"], sc["output.precision"], [], [], [])
        return w

    _resumed_wall = 0.0
    _wall0 = None

    # -- writing ------------------------------------------------------------
    def write_frame(self, sim, failed: bool = False) -> None:
        import time as _time

        if self._wall0 is None:
            self._wall0 = _time.perf_counter() - self._resumed_wall
        try:
            n = sim.n
            parts, fr, rows = self._parts, self._frames, self._rows
            k, off = self._k, self._off
            data = {name: np.ascontiguousarray(sim.field(name), dtype=self._dtypes[name])
                    for name in self.fields}
            # whole chunks: compressed in threads, written as they are
            direct = [name for name in self._gzip
                      if n and off % rows[name] == 0 and n % rows[name] == 0]
            packed = dict(zip(direct, _pool().map(
                lambda name: deflate_chunks(data[name], rows[name], self._gzip[name]),
                direct)))
            for name in self.fields:
                ds = parts[name]
                tail = self._tails[name]
                ds.resize((off + n,) + tail)
                if name in packed:
                    at = (0,) * len(tail)
                    for c, chunk in enumerate(packed[name]):
                        ds.id.write_direct_chunk((off + c * rows[name],) + at, chunk)
                else:
                    ds[off:off + n] = data[name]
                ds.flush()
            stats = sim.solver_stats() or {}
            for name, val in ([(s, stats[s]) for s in SOLVER_FRAMES if s in fr] +
                              [("step", sim.steps), ("wall", _time.perf_counter() - self._wall0),
                               ("offset", off), ("count", n), ("time", sim.time)]):
                ds = fr[name]
                ds.resize((k + 1,))
                ds[k] = val
                ds.flush()
            self._k, self._off = k + 1, off + n
            if failed:
                self.set_status("unstable", sim.unstable["message"], step=sim.steps, time=sim.time,
                                failed_frame=k)
            else:
                self._checkpoint(sim)
        except (OSError, ValueError, RuntimeError) as e:  # h5py: a failed flush (full disk) is a RuntimeError
            raise OutputError(f"writing {self.path} failed at frame {sim.frames} ({e}); the frames "
                              "before it are kept and readable") from None

    def _checkpoint(self, sim) -> None:
        cd = self._current
        cur = int(cd[()])
        slot = 1 if cur == 0 else 0
        st = sim.get_state()
        for name, ds in self._slots[slot].items():
            data = st[name]
            ds.resize(data.shape)
            ds[...] = data
            ds.flush()
        cd[()] = slot
        cd.flush()

    def set_status(self, state: str, message: str, step: int = -1, time: float = -1.0,
                   failed_frame: int = -1) -> None:
        st = dict(state=state, message=message, step=int(step), time=float(time),
                  failed_frame=int(failed_frame))
        raw = json.dumps(st).encode()
        if len(raw) > STATUS_BYTES:
            st["message"] = message[: STATUS_BYTES // 2] + " ..."
            raw = json.dumps(st).encode()[:STATUS_BYTES]
        ds = self.f["status"]
        ds[()] = np.bytes_(raw.ljust(STATUS_BYTES))
        ds.flush()

    def close(self, state: str | None = None, message: str = "", sim=None) -> None:
        if self.f is None:
            return
        try:
            if state is not None:
                self.set_status(state, message, step=sim.steps if sim else -1,
                                time=sim.time if sim else -1.0,
                                failed_frame=self._failed_frame())
            fr = self.f["frames"]
            k = fr["time"].shape[0]
            times = fr["time"][...]
            offs = fr["offset"][...]
            counts = fr["count"][...]
            dim = int(self.f.attrs["dim"])
            self.f.close()
            write_xdmf(self.path, dim, self.fields, str(self.out_dtype), times[:k], offs[:k],
                       counts[:k])
        except (OSError, ValueError, RuntimeError):
            # HDF5 keeps a file it could not flush (a full disk) open, and its own clean-up
            # at the interpreter's exit then crashes (seen with h5py 3.x on HDF5 1.14): the
            # command line leaves without that clean-up when this is set (cli.run)
            self.close_failed = True
            try:
                self.f.close()
            except Exception:  # noqa: BLE001 - closing a broken file must not hide the first error
                pass
        self.f = None

    def _failed_frame(self) -> int:
        try:
            return int(json.loads(self.f["status"][()].decode().strip())["failed_frame"])
        except (ValueError, KeyError):
            return -1


def writer_tag() -> str:
    """The status message while running: which process writes the file."""
    return f"written by pid {os.getpid()} on {socket.gethostname()}"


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


def rebuild_file(p: Path) -> None:
    """Copy every object of p (readable in SWMR mode) into a fresh file that replaces it;
    the copies keep their chunking, filters and growable shapes."""
    tmp = p.with_name(p.name + ".partial")
    with h5py.File(p, "r", swmr=True) as src, h5py.File(tmp, "w", libver="latest") as dst:
        for k, v in src.attrs.items():
            dst.attrs[k] = v
        for name in src:
            src.copy(src[name], dst, name=name)
    os.replace(tmp, p)
