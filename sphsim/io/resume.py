"""Continuing a run in its own file (`sphsim run --resume OUT.h5`): the file is read and
checked as any reader does (reader.open_run), its scene compared with the one given (or
taken from the file itself: /scene and /overrides), the solver set to its last checkpoint,
and the file reopened for writing from there, locked as a new run's is (files.FileLock).
It uses both sides of the format, so it sits above the writer and the reader, neither of
which imports the other."""

from __future__ import annotations

import datetime
import json
from pathlib import Path

import h5py

from ..errors import InputError
from .files import Busy, FileLock, check_target, kind_of
from .reader import open_run
from .writer import HISTORY_BYTES, LIBVER, Writer, rebuild_file, writer_tag
from .xdmf import sidecar_path

# parameters a resume may change: how long the run goes on (recorded in /parameters and
# /history), and where a scene would write (the resumed file is the one named)
MAY_CHANGE = ("time.duration", "output.path")


def scene_of_run(path, overrides=()):
    """The scene a run file was made with (its /scene text and /overrides), with more
    `table.key=value` overrides on top: `sphsim run --resume OUT.h5` needs no scene."""
    from ..scene.loader import parse_scene

    with open_run(path) as run:
        text, stored = run.scene_text, list(run.overrides)
    if not text.strip():
        raise InputError(f"--resume {path}: the file holds no scene text; give the scene it was "
                         "made from: sphsim run SCENE.toml --resume ...")
    return parse_scene(text, f"{path}:/scene", stored + list(overrides))


def changed_parameters(file_params: dict, scene_params: dict) -> list[str]:
    """Names of the parameters whose values differ (compared as the file stores them, JSON)."""
    new = json.loads(json.dumps(scene_params, sort_keys=True))
    keys = sorted(set(file_params) | set(new))
    return [k for k in keys if file_params.get(k, "<absent>") != new.get(k, "<absent>")]


def _open_rw(p: Path):
    try:
        return h5py.File(p, "r+", libver=LIBVER)
    except ValueError:  # a file written with a newer format than LIBVER (an older sphsim)
        return h5py.File(p, "r+", libver="latest")


def resume(path, sim) -> Writer:
    """Open `path` to continue the run; sets `sim` to its last checkpoint."""
    p = Path(path)
    if kind_of(p) not in (None, "file"):
        raise InputError(f"--resume {p} is {kind_of(p)}, not a regular file; give the run file "
                         "itself")
    with open_run(p) as run:
        if run.dim != sim.dim:
            raise InputError(f"--resume {p}: the file is a {run.dim}D run but the scene is "
                             f"{sim.dim}D; give the scene the file was made from")
        state, message, params = run.status_state, str(run.status.get("message", "")), run.parameters
    check_target(sidecar_path(p), True, f"--resume {p}: its XDMF sidecar")
    resolved = sim.scene.resolved()
    changed = [k for k in changed_parameters(params, resolved) if k not in MAY_CHANGE] if params else []
    if changed:
        shown = ", ".join(f"{k} ({_value(params.get(k))} in the file, {_value(resolved.get(k))} now)"
                          for k in changed[:6]) + (" ..." if len(changed) > 6 else "")
        raise InputError(f"--resume {p}: the scene differs from the run's: {shown}; a file holds "
                         "one set-up, so resume with the same scene and --set options (or none: "
                         f"sphsim run --resume {p} takes them from the file); only "
                         "time.duration may change")
    try:
        lock = FileLock(p)
    except Busy:
        raise InputError(f"--resume {p}: the run is still being written by process "
                         f"{_pid(message)}; stop it first (Ctrl-C), then resume") from None
    except OSError as e:
        raise InputError(f"--resume {p}: cannot open it for writing ({e.strerror or e})") from None
    try:
        return _reopen(p, sim, lock, state, params, resolved)
    except BaseException:
        lock.release()
        raise


def _pid(message: str) -> str:
    import re

    m = re.search(r"pid (\d+)", message)
    return m.group(1) if m else "(unknown)"


def _value(v) -> str:
    return "absent" if v is None else json.dumps(v)


def _reopen(p: Path, sim, lock: FileLock, state: str, params: dict, resolved: dict) -> Writer:
    try:
        f = _open_rw(p)
    except OSError as e:
        if state != "running" or "already open for write" not in str(e):
            raise InputError(f"--resume {p}: cannot open it for writing ({e})") from None
        # a killed writer leaves the file marked as open for SWMR writing, and HDF5 will
        # not open it for writing again; the lock says no process writes it: rebuild it
        try:
            rebuild_file(p)
            lock.release()
            lock.__init__(p)
            f = _open_rw(p)
        except (OSError, Busy) as e2:
            raise InputError(f"--resume {p}: its writer was killed and the file cannot be "
                             f"reopened ({e2}); it was left as it was") from None
    try:
        cur = int(f["checkpoint/current"][()])
        if cur < 0:
            raise InputError(f"--resume {p}: the file holds no checkpoint yet (the run was "
                             "stopped before its first frame); start it again")
        g = f[f"checkpoint/slot{cur}"]
        st = {name: g[name][...] for name in ("pos", "vel", "ids", "meta", "rho") if name in g}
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
        if "probes" in f:  # samples after the checkpoint will be taken again
            g = f["probes"]
            keep = int((g["time"][...] <= sim.time * (1 + 1e-12)).sum())
            for name in g:
                g[name].resize((keep,) + g[name].shape[1:])
        prec = f.attrs["precision"]
        _record(f, sim, params, resolved)
    except (KeyError, OSError, ValueError) as e:
        f.close()
        raise InputError(f"--resume {p}: the file is damaged or incomplete ({e}); it was left "
                         "as it was") from None
    except InputError:
        f.close()
        raise
    w = Writer(f, p, [x for x in ("position", "velocity", "density", "pressure", "id") if x in fields],
               prec)
    w.lock = lock
    w._resumed_wall = float(fr["wall"][frames - 1]) if frames else 0.0
    f.swmr_mode = True
    w.set_status("running", f"resumed; {writer_tag()}")
    return w


def _record(f: h5py.File, sim, params: dict, resolved: dict) -> None:
    """The resume in /history (JSON list: scene time, step, frame and the parameters it
    changed, old and new); a changed time.duration goes into /parameters too. Done before
    SWMR writing starts, when objects may still be made."""
    changed = {k: [params.get(k), json.loads(json.dumps(resolved.get(k)))]
               for k in MAY_CHANGE if k in params and params.get(k) != resolved.get(k)}
    if "time.duration" in changed:
        params = dict(params, **{"time.duration": resolved["time.duration"]})
        f["parameters"][()] = json.dumps(params, sort_keys=True)
        # and in the file's own --set options, so that a resume without a scene goes on
        # to the new duration
        stored = json.loads(f["overrides"][()]) if "overrides" in f else []
        stored.append(f"time.duration={resolved['time.duration']!r}")
        if "overrides" in f:
            del f["overrides"]
        f.create_dataset("overrides", data=json.dumps(stored))
    entry = dict(at=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                 time=sim.time, step=sim.steps, frame=sim.frames, changed=changed)
    if "history" not in f:
        f.create_dataset("history", data=" " * HISTORY_BYTES, dtype=f"S{HISTORY_BYTES}")
    try:
        past = json.loads(bytes(f["history"][()]).decode().strip() or "[]")
    except ValueError:
        past = []
    past.append(entry)
    while past and len(json.dumps(past)) > HISTORY_BYTES:
        past.pop(0)  # (the oldest go first; the file keeps the newest resumes)
    f["history"][()] = json.dumps(past).encode().ljust(HISTORY_BYTES)


def repair(path) -> str:
    """Make the file of a killed run readable by every HDF5 tool (`sphsim repair OUT.h5`):
    clear the marks its SWMR writer left (reader.clear_write_marks) and set its status from
    "running" to "interrupted". Refused while a run writes the file. Returns what was done."""
    from .files import is_locked, live_writer
    from .reader import clear_write_marks

    p = Path(path)
    if kind_of(p) != "file":
        raise InputError(f"repair {p}: " + ("no such file" if kind_of(p) is None else
                                            f"is {kind_of(p)}, not a run file"))
    if is_locked(p):
        raise InputError(f"repair {p}: a run is still writing it; let it end or stop it (Ctrl-C)")
    done = []
    try:
        h5py.File(p, "r").close()
    except OSError as e:
        if "already open for write" not in str(e):
            raise InputError(f"repair {p}: cannot be read as HDF5 ({e}); sphsim repairs only the "
                             "marks a killed run leaves") from None
        if not clear_write_marks(p):
            raise InputError(f"repair {p}: the marks of its killed writer could not be cleared "
                             "(not writable, or not an HDF5 1.10+ superblock)")
        done.append("cleared the marks of its killed writer")
    with open_run(p) as run:
        state, message, step, t = (run.status_state, str(run.status.get("message", "")),
                                   run.status.get("step", -1), run.status.get("time", -1.0))
        frames = run.n_frames
        last_t = float(run.times[-1]) if frames else 0.0
    if state == "running" and live_writer(message) is None:
        with h5py.File(p, "r+") as f:
            st = dict(state="interrupted", message=f"its writer was killed ({message}); "
                      f"repaired after frame {frames - 1} (t = {last_t:.6g} s)", step=int(step),
                      time=float(t), failed_frame=-1)
            raw = json.dumps(st).encode()[: f["status"].dtype.itemsize]
            f["status"][()] = raw.ljust(f["status"].dtype.itemsize)
        done.append("set its status from 'running' to 'interrupted'")
    return "; ".join(done) if done else "nothing to repair: it opens in every HDF5 reader"
