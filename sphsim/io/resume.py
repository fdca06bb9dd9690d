"""Continuing a run in its own file (`sphsim run --resume OUT.h5`): the file is read and
checked as any reader does (reader.open_run), the solver set to its last checkpoint, and
the file reopened for writing from there. It uses both sides of the format, so it sits
above the writer and the reader, neither of which imports the other."""

from __future__ import annotations

from pathlib import Path

import h5py

from ..errors import InputError
from .reader import open_run
from .writer import Writer, live_writer, rebuild_file, writer_tag


def resume(path, sim) -> Writer:
    """Open `path` to continue the run; sets `sim` to its last checkpoint."""
    p = Path(path)
    with open_run(p) as run:
        if run.dim != sim.dim:
            raise InputError(f"--resume {p}: the file is a {run.dim}D run but the scene is "
                             f"{sim.dim}D; give the scene the file was made from")
        state, message = run.status_state, str(run.status.get("message", ""))
    try:
        f = h5py.File(p, "r+", libver="latest")
    except OSError as e:
        if state != "running" or "already open for write" not in str(e):
            raise InputError(f"--resume {p}: cannot open it for writing ({e})") from None
        # a killed writer leaves the file marked as open for SWMR writing, and HDF5 will
        # not open it for writing again: unless its writer still runs, rebuild it
        pid = live_writer(message)
        if pid is not None:
            raise InputError(f"--resume {p}: the run is still being written by process {pid}; "
                             "stop it first (Ctrl-C), then resume") from None
        try:
            rebuild_file(p)
            f = h5py.File(p, "r+", libver="latest")
        except OSError as e2:
            raise InputError(f"--resume {p}: its writer was killed and the file cannot be "
                             f"reopened ({e2}); it was left as it was") from None
    try:
        cur = int(f["checkpoint/current"][()])
        if cur < 0:
            raise InputError(f"--resume {p}: the file holds no checkpoint yet (the run was "
                             "stopped before its first frame); start it again")
        g = f[f"checkpoint/slot{cur}"]
        st = dict(pos=g["pos"][...], vel=g["vel"][...], ids=g["ids"][...], meta=g["meta"][...])
        if sim.stepper.carried:
            if "carried" not in g:
                raise InputError(f"--resume {p}: the file was not made with solver.scheme = "
                                 f"'{sim.scene['solver.scheme']}'; give the scene it was made from")
            st["carried"] = g["carried"][...]
        if st["pos"].dtype != sim.dtype:
            raise InputError(f"--resume {p}: the run used {st['pos'].dtype} but the scene asks "
                             f"for {sim.dtype}; give the same scene")
        if len(st["meta"]) != 6 + 2 * len(sim.emitters):
            raise InputError(f"--resume {p}: the scene does not match the file (emitters "
                             "differ); give the scene the file was made from")
        sim.set_state(st)
        # frames written after the checkpoint are dropped: they will be written again
        frames = sim.frames
        fr = f["frames"]
        rows = int(fr["offset"][frames - 1] + fr["count"][frames - 1]) if frames else 0
        for name in fr:  # (time, step, wall, offset, count, and a solver's figures)
            fr[name].resize((frames,))
        fields = list(f["particles"].keys())
        for name in fields:
            ds = f[f"particles/{name}"]
            ds.resize((rows,) + ds.shape[1:])
        prec = f.attrs["precision"]
    except (KeyError, OSError, ValueError) as e:
        f.close()
        raise InputError(f"--resume {p}: the file is damaged or incomplete ({e}); it was left "
                         "as it was") from None
    except InputError:
        f.close()
        raise
    w = Writer(f, p, [x for x in ("position", "velocity", "density", "pressure", "id") if x in fields],
            prec)
    w._resumed_wall = float(fr["wall"][frames - 1]) if frames else 0.0
    f.swmr_mode = True
    w.set_status("running", f"resumed; {writer_tag()}")
    return w
