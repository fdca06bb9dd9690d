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
from .files import FileLock, check_target, is_locked, kind_of, live_writer  # noqa: F401 (live_writer: the API of before)
from .xdmf import SIDECAR_SUFFIX, sidecar_path, write_xdmf

# The HDF5 format versions the file is written in: v110 (HDF5 1.10, the first with SWMR) up
# to v114, so that HDF5 1.10-1.14 readers (ParaView, VTK's XDMF reader, older h5py) read
# it; 'latest' with HDF5 2.0 writes layout messages those readers reject.
LIBVER = ("v110", "v114")

STATUS_BYTES = 1024
HISTORY_BYTES = 4096  # /history: JSON list of the resumes (time, step, changed parameters)
SIDECAR_EVERY = 5.0  # s of wall time between sidecar rewrites during a run
# a checkpoint slot's datasets (Simulation.get_state; rho only with density.method =
# "continuity": the densities and the last step's dt, which the next step's densities take;
# carried only with a scheme that carries arrays over steps: dfsph's warm starts)
CHECKPOINT = ("pos", "vel", "ids", "meta", "rho", "carried")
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
    """Fail early (before any work) on an output path that cannot be used: the one rule of
    files.check_target for the run file and its XDMF sidecar, and no other run writing it."""
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if p.suffix.lower() == SIDECAR_SUFFIX:
        raise InputError(f"output {p}: {SIDECAR_SUFFIX} is the name of the XDMF sidecar sphsim "
                         f"writes beside the run file; name the run file {p.with_suffix('.h5')}")
    if not folder.is_dir():
        raise InputError(f"output {p}: the folder {folder} does not exist; create it or give "
                         "another --out path")
    if not os.access(folder, os.W_OK):
        raise InputError(f"output {p}: the folder {folder} is not writable; give another --out path")
    if kind_of(p) == "a folder":
        raise InputError(f"output {p}: is a folder; give a file name such as {p / 'out.h5'}")
    exists = check_target(p, overwrite, "output",
                          f"--resume {p} to continue it, or give another --out path")
    check_target(sidecar_path(p), overwrite, f"output {p}: its XDMF sidecar",
                 "or give another --out path")
    if exists and is_locked(p):
        raise InputError(f"output {p} is being written by another sphsim run{_pid_text(p)}; "
                         "wait for it to end or stop it, or give another --out path")
    return p


def _pid_text(p: Path) -> str:
    """' (process N)' from the status of a run file being written, or ''."""
    try:
        with h5py.File(p, "r", swmr=True) as f:
            m = re.search(r"pid (\d+)", bytes(f["status"][()]).decode(errors="replace"))
        return f" (process {m.group(1)})" if m else ""
    except Exception:  # noqa: BLE001 - only for the message
        return ""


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
                        for name in CHECKPOINT if name in f[f"checkpoint/slot{slot}"]}
                       for slot in (0, 1)]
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
        # the frame table as the sidecar lists it, kept here: after a failed write (a full
        # disk) the file may not be readable back, and the sidecar must still list the frames
        self._table = [fr[name][:k].tolist() for name in ("time", "offset", "count")]
        self.dim = int(f.attrs["dim"])
        self.name = str(f.attrs.get("scene_name", ""))
        self.lock: FileLock | None = None  # held from create / resume to close
        self._sidecar_at = 0.0  # perf_counter of the last sidecar written during the run

    # -- opening ------------------------------------------------------------
    @classmethod
    def create(cls, path, sim, overwrite: bool = False) -> "Writer":
        """A new run file at path (files.check_target's rule; --overwrite replaces a
        regular file no run is writing). It is written as a hidden temporary file, locked,
        and given its name once it is a valid sphsim file."""
        p = check_output_path(path, overwrite)
        tmp = p.with_name(f".{p.name}.{os.getpid()}.partial")
        try:
            f = h5py.File(tmp, "w", libver=LIBVER)
        except (OSError, ValueError) as e:
            raise InputError(f"output {p}: cannot be created ({e})") from None
        w = None
        try:
            w = cls._fill(f, p, sim)
            w.lock = FileLock(tmp)
            f.swmr_mode = True
            w.set_status("running", writer_tag())
            if kind_of(p) is not None and not overwrite:
                raise InputError(f"output {p} appeared while the run started; pass --overwrite "
                                 "to replace it, or give another --out path")
            if is_locked(p):  # (another run took it since the check)
                raise InputError(f"output {p} is being written by another sphsim run; give "
                                 "another --out path")
            check_target(sidecar_path(p), overwrite, f"output {p}: its XDMF sidecar")
            os.replace(tmp, p)
        except BaseException:
            if w is not None and w.lock is not None:
                w.lock.release()
            try:
                f.close()
            except Exception:  # noqa: BLE001 - the first error is the one to report
                pass
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        w.write_sidecar()
        return w

    @classmethod
    def _fill(cls, f: h5py.File, p: Path, sim) -> "Writer":
        sc = sim.scene
        dim = sim.dim
        comp = sc["output.compression"]
        ckw = {} if comp == "none" else ({"compression": "gzip", "compression_opts": sc["output.level"]}
                                         if comp == "gzip" else {"compression": "lzf"})
        rows = chunk_rows(sim.n)
        attrs = dict(format="sphsim", format_version=FORMAT_VERSION, dim=dim,
                     precision=sc["output.precision"], sim_precision=sc["scene.precision"],
                     particle_radius=sc["fluid.particle_radius"], spacing=sc["fluid.spacing"],
                     smoothing_length=sc["fluid.h"], mass=sc["fluid.mass"],
                     rest_density=sc["fluid.rest_density"], scene_name=sc["scene.name"],
                     created=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                     **run_info())
        f.attrs.update(attrs)
        f.create_dataset("scene", data=sc.text)
        f.create_dataset("overrides", data=json.dumps(list(sc.overrides)))
        f.create_dataset("parameters", data=json.dumps(sc.resolved(), sort_keys=True))
        f.create_dataset("history", data=" " * HISTORY_BYTES, dtype=f"S{HISTORY_BYTES}")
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
        for slot in (0, 1):  # (chunks sized to the run like the frames': a 100-particle run's
            # checkpoint took 1 MiB a dataset with chunks of 65,536)
            g = f.create_group(f"checkpoint/slot{slot}")
            g.create_dataset("pos", shape=(dim, 0), maxshape=(dim, None), dtype=sdt, chunks=(dim, rows))
            g.create_dataset("vel", shape=(dim, 0), maxshape=(dim, None), dtype=sdt, chunks=(dim, rows))
            g.create_dataset("ids", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(rows,))
            g.create_dataset("meta", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(64,))
            if sc["density.method"] == "continuity":  # its densities are state (get_state's rho)
                g.create_dataset("rho", shape=(0,), maxshape=(None,), dtype=sdt, chunks=(rows,))
            carried = sum(a.shape[0] for a in sim.stepper.carried)
            if carried:
                g.create_dataset("carried", shape=(carried, 0), maxshape=(carried, None), dtype=sdt,
                                 chunks=(carried, rows))
        f.create_dataset("checkpoint/current", data=np.int64(-1))
        if getattr(sim, "probes", None) is not None:
            create_probes(f, sim.probes, sc["fluid.spacing"])
        return cls(f, p, list(sc["output.fields"]), sc["output.precision"])

    def write_sidecar(self) -> None:
        """The XDMF sidecar for the frames written so far (xdmf.write_xdmf)."""
        import time as _time

        self._sidecar_at = _time.perf_counter()
        write_xdmf(self.path, self.dim, self.fields, str(self.out_dtype), *self._table,
                   name=self.name)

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
            for column, val in zip(self._table, (sim.time, off, n)):
                column.append(val)
            self.write_probes(sim)
            if failed:
                self.set_status("unstable", sim.unstable["message"], step=sim.steps, time=sim.time,
                                failed_frame=k)
            else:
                self._checkpoint(sim)
            if _time.perf_counter() - self._sidecar_at > SIDECAR_EVERY:
                self.write_sidecar()  # (a killed run's sidecar lists its frames too)
        except (OSError, ValueError, RuntimeError) as e:  # h5py: a failed flush (full disk) is a RuntimeError
            raise OutputError(f"writing {self.path} failed at frame {sim.frames} ({e}); the frames "
                              "before it are kept and readable") from None

    def write_probes(self, sim) -> None:
        """Append the probes' samples taken since the last call (each frame, and at close:
        a stopped run keeps every sample taken)."""
        pr = getattr(sim, "probes", None)
        if pr is None or "probes" not in self.f:
            return
        times, steps, vals = pr.take()
        if not len(times):
            return
        g = self.f["probes"]
        k = g["time"].shape[0]
        for name, data in [("time", times), ("step", steps)] + list(vals.items()):
            ds = g[name]
            ds.resize((k + len(data),) + ds.shape[1:])
            ds[k:] = data
            ds.flush()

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
        """Set the final status (state None: leave it), write the sidecar, close the file
        and release its lock. A failure to close (a full disk) sets close_failed."""
        if self.f is None:
            return
        try:
            if sim is not None:
                self.write_probes(sim)
            if state is not None:
                self.set_status(state, message, step=sim.steps if sim else -1,
                                time=sim.time if sim else -1.0,
                                failed_frame=self._failed_frame())
        except (OSError, ValueError, RuntimeError):
            self.close_failed = True
        try:  # the frames the file holds (a write that failed midway may have added one)
            fr = self.f["frames"]
            k = min(fr[name].shape[0] for name in ("time", "offset", "count"))
            if k > len(self._table[0]):
                self._table = [fr[name][:k].tolist() for name in ("time", "offset", "count")]
        except (OSError, ValueError, RuntimeError, KeyError):
            pass
        self.write_sidecar()  # before the file closes: the lock still holds it
        try:
            self.f.close()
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
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    def _failed_frame(self) -> int:
        try:
            return int(json.loads(self.f["status"][()].decode().strip())["failed_frame"])
        except (ValueError, KeyError):
            return -1


def create_probes(f: h5py.File, probes, spacing: float) -> None:
    """The /probes group (docs/output-format.md): time and step of each sample, and a
    dataset per probe, gauge and force with its kind, unit and positions as attributes."""
    g = f.create_group("probes")
    g.attrs.update(rate=probes.rate, unit_rate="1/s", spacing=spacing,
                   note="points within half a spacing of a wall sample half a spacing into "
                        "the fluid (sampled_at); Shepard-normalised kernel averages")
    g.create_dataset("time", shape=(0,), maxshape=(None,), dtype="f8", chunks=(4096,))
    g["time"].attrs["unit"] = "s"
    g.create_dataset("step", shape=(0,), maxshape=(None,), dtype="i8", chunks=(4096,))
    for it in probes.items:
        shape = it["shape"]
        ds = g.create_dataset(it["name"], shape=(0,) + shape, maxshape=(None,) + shape,
                              dtype="f8", chunks=(4096,) + shape)
        ds.attrs.update(kind=it["kind"], field=it["field"], unit=it["unit"],
                        unit_positions="m", **it["attrs"])


def writer_tag() -> str:
    """The status message while running: which process writes the file."""
    return f"written by pid {os.getpid()} on {socket.gethostname()}"


def rebuild_file(p: Path) -> None:
    """Copy every object of p (readable in SWMR mode) into a fresh file that replaces it;
    the copies keep their chunking, filters and growable shapes."""
    tmp = p.with_name(p.name + ".partial")
    with h5py.File(p, "r", swmr=True) as src, h5py.File(tmp, "w", libver=LIBVER) as dst:
        for k, v in src.attrs.items():
            dst.attrs[k] = v
        for name in src:
            src.copy(src[name], dst, name=name)
    os.replace(tmp, p)
