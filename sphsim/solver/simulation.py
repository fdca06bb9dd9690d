"""The step loop: scene -> particles -> steps -> frames (to a writer).

`Simulation(scene)` sets up the particles and the compiled step; `run()`
advances to the scene's duration, hands frames to a writer (output.Writer) at
every output interval, and stops loudly if the stability watch fires.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from . import layout as L
from ..errors import SceneError, UnstableError
from ..physics.energy import energy, eos_of
from .integrator import WATCH_CAUSES
from ..scene.particles import Emitter, initial_particles, lattice_neighbours, resting_pressure
from ..scene.loader import Scene
from .scheme import DtLimits
from .probes import Sampler
from .stepper import Stepper


def check_size(sc: Scene) -> int:
    """Refuse, as bad input and before allocating anything, a scene with more
    particles than the solver can index (2^28) or this machine's memory can hold.
    Returns the largest particle count (blocks plus emitter capacity)."""
    s, dim = sc["fluid.spacing"], sc.dim
    count = 0
    for b in sc.blocks:
        k = 1
        for a0, a1 in zip(b["lo"], b["hi"]):
            k *= math.floor((a1 - a0) / s + 1e-9)
        count += k
    for e in sc.emitters:
        layer = (2 * math.floor(e["radius"] / s + 1e-9) + 1) ** (dim - 1)  # nozzle lattice
        count += max(layer, e["max_particles"])
    item = np.dtype(sc["scene.precision"]).itemsize
    lat = lattice_neighbours(dim, sc["fluid.h_ratio"])
    # the Stepper's arrays (the neighbour list as if full rows of 1.5 lattice neighbours)
    per = (5 * dim + 2) * item + 16 + 1 + 12 + 4 * (int(1.5 * lat) + 8) + 8 + 12
    need = count * per
    mem = available_memory()
    if count > L.MAX_PARTICLES or (mem and need > mem):
        limit = (f"the solver's limit of {L.MAX_PARTICLES:,}" if count > L.MAX_PARTICLES else
                 f"the {mem / 2**30:.1f} GiB of memory available now (it would need "
                 f"{need / 2**30:.3g} GiB)")
        raise SceneError(f"{sc.source}: the scene would hold {count:.4g} particles, more than "
                         f"{limit}; use a coarser fluid.spacing (now {s:g} m) or smaller blocks "
                         "and emitters")
    return count


def available_memory() -> int:
    """Bytes of memory available now (Linux MemAvailable: free plus reclaimable cache), else
    the total; 0 when unknown. The total passed 8e7 particles that then failed allocating."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 0


ENERGY_EVERY = 10  # steps between checks of the energy watch


class Simulation:
    """The particles of a scene and its compiled step (SI units). advance() takes one step
    and returns its dt (s); run(writer) steps to time.duration writing frames; time (s),
    steps, frames and n (particles now) say where it is. field(name) is a live view of the
    solver's arrays: the solver re-sorts its particles by grid cell, so copy what you keep
    and use field("id") to tell particles apart."""

    def __init__(self, scene: Scene, phased: bool = False):
        self.scene = sc = scene
        self.dim = sc.dim
        self.dtype = np.dtype(sc["scene.precision"])
        self.choices = L.choices_from_scene(sc)
        self.prm = L.param_vector(sc, self.dtype)
        self.h = sc["fluid.h"]
        self.c = sc["eos.sound_speed"]
        self.cfl = sc["time.cfl"]
        self.av_beta = sc["viscosity.beta"]
        nu = sc["viscosity.nu"] if sc["viscosity.model"] == "morris" else (
            sc["viscosity.epsilon"] / sc["fluid.rest_density"])
        self.nu_est = nu
        check_size(sc)
        pos, vel = initial_particles(sc)
        self.emitters = [Emitter(e, sc["fluid.spacing"]) for e in sc.emitters]
        cap = pos.shape[1] + sum(e.capacity(sc["time.duration"]) for e in self.emitters)
        lat = lattice_neighbours(self.dim, sc["fluid.h_ratio"])
        self.lattice_neighbours = lat
        obst = np.array([[o["lo"], o["hi"]] for o in sc.obstacles], float).reshape(-1, 2, self.dim)
        self.stepper = self._make_stepper(pos, vel, cap,
                                          int(lat * (1 + sc["kernel.skin"]) ** self.dim) + 8,
                                          obst, phased)
        if sc["solver.scheme"] == "dfsph":  # its solve starts from a resting block's pressure
            self.stepper.warm[0, :pos.shape[1]] = resting_pressure(sc) / sc["fluid.rest_density"] ** 2
        # what an incompressible scheme's solves read (dfsph.py): its tolerances [fractions]
        # and iteration limits, and the flow limit of a step at rest speeds
        self.stepper.scene_solver = dict(
            density_tolerance=sc["solver.density_tolerance"] / 100,
            divergence_tolerance=sc["solver.divergence_tolerance"] / 100,
            min_iterations=sc["solver.min_iterations"], max_iterations=sc["solver.max_iterations"])
        self.stepper.dt_ref_rule = lambda v2: min(self.dt_limits(0.0, v2).smallest(),
                                                  sc["time.dt_max"])
        self.next_id = pos.shape[1]
        self.time = 0.0
        self.steps = 0
        self.frames = 0  # frames written
        self.next_frame = 0.0  # scene time of the next frame
        self.last_dt = 0.0
        self.wall_steps = 0.0  # s spent in steps
        self.wall_output = 0.0  # s spent writing
        self.unstable: dict | None = None
        self._energy: list | None = None  # energy watch: [E at its first check, scale]
        self._energy_in = 0.0  # kinetic + potential energy brought in by emitters since then
        self._energy_fail: float | None = None
        self._eos: dict | None = None  # metrics.eos_of, for the energy watch
        self.settle_steps = 0  # steps of settle() before step 0
        self._solver_sum = np.zeros(4)  # a scheme's solves since the last frame (solver_stats)
        self._solver_steps = 0
        # the scene's probes, gauges and forces (probes.py); None: none, nothing compiled
        self.probes = Sampler(sc, self.choices) if sc.probes or sc.gauges or sc.forces else None

    def _make_stepper(self, pos, vel, cap: int, hint: int, obst, phased: bool) -> Stepper:
        """The stepper of the initial particles (a rank's in parallel/rank.py)."""
        return Stepper(self.choices, self.prm, pos, vel, np.arange(pos.shape[1]), cap, hint,
                       obst, phased=phased, scheme=self.scene["solver.scheme"])

    # -- views of the current state (first n particles) ---------------------
    @property
    def n(self) -> int:
        return self.stepper.n

    def field(self, name: str) -> np.ndarray:
        """A live view of one field of the n particles now, in the solver's row order:
        position (n, dim) m, velocity (n, dim) m/s, density (n,) kg/m^dim, pressure (n,) Pa,
        id (n,). The next step changes it (and may re-sort the rows)."""
        s, n = self.stepper, self.stepper.n
        return {"position": lambda: s.pos[:, :n].T, "velocity": lambda: s.vel[:, :n].T,
                "density": lambda: s.rho[:n], "pressure": lambda: s.prs[:n],
                "id": lambda: s.ids[:n]}[name]()

    # -- time step ----------------------------------------------------------
    def dt_limits(self, amax2: float, vmax2: float) -> DtLimits:
        """The scheme's time-step limits for the largest |a|^2 and |v|^2 of a step."""
        return self.stepper.scheme.dt_limits(self, amax2, vmax2)

    def _dt_rule(self, amax2: float, vmax2: float) -> float:
        sc = self.scene
        if sc["time.dt"] > 0:
            return sc["time.dt"]
        lim = self.dt_limits(amax2, vmax2).smallest()
        if lim < sc["time.dt_min"]:
            self._collapse = lim
            lim = sc["time.dt_min"]
        dt = min(lim, sc["time.dt_max"])
        to_frame = self.next_frame - self.time
        if 0 < to_frame < dt:  # land on the frame time
            dt = to_frame
        return dt

    # -- start-up -----------------------------------------------------------
    def summary(self) -> dict:
        """Counts, lattice neighbours, initial density and dt limits, before step 0."""
        s = self.stepper
        s.neighbour_pass()
        n = s.n
        rho0 = self.scene["fluid.rest_density"]
        ratio = s.rho[:n] / rho0 if n else np.zeros(1)
        g = np.linalg.norm(self.scene["gravity.g"])
        v0 = float(np.sqrt((s.vel[:, :n] ** 2).sum(0).max())) if n else 0.0
        lim = self.dt_limits(g * g, v0 * v0)
        fixed = self.scene["time.dt"]
        frames = int(math.floor(self.scene["time.duration"] / self.scene["output.interval"] + 1e-9)) + 1
        fields = self.scene["output.fields"]
        per_particle = sum({"position": self.dim, "velocity": self.dim, "density": 1,
                            "pressure": 1}.get(f, 0) for f in fields)
        per_particle *= np.dtype(self.scene["output.precision"]).itemsize
        per_particle += 8 * ("id" in fields)
        n_end = s.capacity
        interior = s.neighbour_counts() - 1  # the counts include the particle itself
        return dict(
            particles=n, capacity=s.capacity,
            lattice_neighbours=self.lattice_neighbours,
            mean_neighbours=float(interior.mean()) if interior.size else 0.0,
            max_neighbours=int(interior.max()) if n else 0,
            density_ratio=(float(ratio.mean()), float(ratio.min()), float(ratio.max())) if n else (0, 0, 0),
            dt_sound=lim.sound, dt_force=lim.force, dt_viscosity=lim.viscosity, dt_flow=lim.flow,
            dt=fixed if fixed > 0 else min(lim.smallest(), self.scene["time.dt_max"]),
            adaptive=fixed <= 0, frames=frames,
            output_bytes=int(frames * (n + n_end) / 2 * per_particle),
            memory_bytes=s.bytes_allocated(),
        )

    # -- running ------------------------------------------------------------
    def emit(self) -> None:
        for e in self.emitters:
            for pos, vel in e.due(self.time):
                k = self.stepper.add_particles(pos, vel, self.next_id)
                self.next_id += k
                self._energy_in += self.brought_in(pos[:, :k], vel[:, :k])

    def brought_in(self, pos, vel) -> float:
        """Kinetic + potential energy of emitted particles [J; J/m in 2D] (the energy
        watch's account)."""
        m, g, lo = self.scene["fluid.mass"], self.scene["gravity.g"], self.scene["domain.lo"]
        return 0.5 * m * float((vel ** 2).sum()) - m * float(((pos.T - lo) @ g).sum())

    def energy(self) -> float:
        """Kinetic + potential (above domain.lo) + elastic energy of the current state
        [J; J/m in 2D] (physics.energy; densities of the last density pass)."""
        if self._eos is None:
            self._eos = eos_of(self.scene)
        s, n = self.stepper, self.stepper.n
        return energy(s.pos[:, :n].T, s.vel[:, :n].T, s.rho[:n], self.scene["fluid.mass"],
                      self.scene["gravity.g"], self.scene["domain.lo"], self._eos)["total"]

    def _watch_energy(self) -> None:
        """The energy watch: every ENERGY_EVERY steps, the total energy may exceed its
        value at the first check (plus what emitters brought in) by at most
        watch.max_energy_growth x (|that| + the kinetic energy of the fluid at Mach 0.01).
        Physical dissipation only lowers it, so growth means the scheme creates energy:
        an explosion the speed and density limits may not see."""
        tol = self.scene["watch.max_energy_growth"]
        if tol <= 0 or (self.steps - 1) % ENERGY_EVERY:
            return
        E = self.energy()
        if not math.isfinite(E):
            return  # the per-particle watch reports non-finite values
        if self._energy is None:
            mass = self.scene["fluid.mass"] * max(self.n, 1)
            self._energy = [E, 0.5 * mass * (0.01 * self.c) ** 2]
            self._energy_in = 0.0
            return
        E0, floor = self._energy
        ref = E0 + self._energy_in
        scale = abs(E0) + abs(self._energy_in) + floor
        if E - ref > tol * scale:
            self._energy_fail = (E - ref) / scale

    def advance(self) -> float:
        """One step (emitters first). Raises UnstableError when the watch fires."""
        self.emit()
        self._collapse = None
        t0 = time.perf_counter()
        dt, nbad = self.stepper.step(self._dt_rule)
        self.wall_steps += time.perf_counter() - t0
        self.time += dt
        self.steps += 1
        self.last_dt = dt
        sv = getattr(self.stepper, "solver", None)
        if sv is not None and self.stepper.scheme.name != "wcsph":
            self._solver_sum += (sv["iterations"], sv["divergence_iterations"],
                                 sv["density_error"], sv["divergence_error"])
            self._solver_steps += 1
        if not nbad and self._collapse is None:
            self._watch_energy()
            if self.probes is not None and self.probes.due(self.time):
                self.probes.sample(self.stepper, self.time, self.steps)
        if nbad or self._collapse is not None or self._energy_fail is not None:
            self.unstable = self._diagnose(nbad)
            raise UnstableError(self.unstable["message"])
        return dt

    def _diagnose(self, nbad: int) -> dict:
        s, n = self.stepper, self.stepper.n
        flags = s.flags[:n]
        bad = np.flatnonzero(flags)
        causes = {WATCH_CAUSES[c]: int(np.count_nonzero(flags == c)) for c in WATCH_CAUSES
                  if np.any(flags == c)}
        ids = s.ids[bad][:10].tolist()
        speed = float(np.sqrt((s.vel[:, bad] ** 2).sum(0)).max()) if bad.size else 0.0
        fail = getattr(s, "solver", {}).get("failure")
        if fail is not None:
            causes = {f"the {fail['kind']} solve did not converge in {fail['iterations']} "
                      f"iterations (mean compression {100 * fail['error']:.3g} %, "
                      f"solver.density_tolerance {100 * fail['tolerance']:.3g} %; "
                      f"solver.max_iterations {self.scene['solver.max_iterations']}); the most "
                      "compressed": int(bad.size)}
        elif self._collapse is not None and not bad.size:
            causes = {f"adaptive time step collapsed to {self._collapse:.3g} s (below time.dt_min)": n}
        elif self._energy_fail is not None and not bad.size:
            why = ("" if self.scene["kernel.gradient"] == "density" else
                   f" (kernel.gradient = '{self.scene['kernel.gradient']}' does not conserve "
                   "energy; 'density' does)")
            causes = {f"total energy (kinetic + potential + elastic) grew by "
                      f"{100 * self._energy_fail:.0f} % of its start, above watch.max_energy_growth "
                      f"= {self.scene['watch.max_energy_growth']:g}: the scheme is creating "
                      f"energy{why}": n}
        cause = "; ".join(f"{k}: {v} particle(s)" for k, v in causes.items())
        hint = ("raise solver.max_iterations, loosen solver.density_tolerance, or take smaller "
                "steps (lower solver.cfl or time.dt_max)") if fail is not None else ("use a smaller time step (time.dt, or time.dt = 0 for adaptive CFL steps), a stiffer "
                "equation of state (raise eos.sound_speed or eos.k) if the fluid compresses, a "
                "softer one if particles are flung out, or a finer resolution (smaller fluid.spacing)")
        lim = (f"limits: speed {self.scene['watch.max_speed']:g} x c = "
               f"{self.scene['watch.max_speed'] * self.c:.4g} m/s, density "
               f"{self.scene['watch.max_density_ratio']:g} x rho0")
        msg = (f"the run went unstable at step {self.steps} (t = {self.time:.6g} s, dt = "
               f"{self.last_dt:.3g} s): {cause} (of {n}); {lim}; max speed among them "
               f"{speed:.4g} m/s; particle ids {ids}{' ...' if bad.size > 10 else ''}. Hint: {hint}.")
        return dict(step=self.steps, time=self.time, causes=causes, ids=s.ids[bad].tolist(),
                    count=int(bad.size), message=msg)

    def run(self, writer=None, progress=None, max_steps: int | None = None, poll=None) -> None:
        """Step to the scene's duration, writing frames; progress(sim) is called every step,
        and poll() after every step, settling included (it may raise to stop the run)."""
        duration = self.scene["time.duration"]
        interval = self.scene["output.interval"]
        if self.steps == 0 and self.frames == 0:
            self.settle(poll)
            self.stepper.neighbour_pass()  # density and pressure for frame 0
            if self.probes is not None:
                self.probes.sample(self.stepper, self.time, self.steps)
            self._frame(writer)
        start = self.steps
        while self.time < duration * (1 - 1e-12):
            if max_steps is not None and self.steps - start >= max_steps:
                return
            try:
                self.advance()
            except UnstableError:
                if writer is not None:
                    self._frame(writer, failed=True)
                raise
            if self.time >= self.next_frame - 1e-9 * interval:
                self._frame(writer)
            if progress is not None:
                progress(self)
            if poll is not None:
                poll()

    SETTLE_DAMPING = 0.98  # the velocities' factor after each settling step

    def settle(self, poll=None) -> int:
        """Before step 0, time.settle seconds of scene time with the velocities damped after
        every step (dynamic relaxation: x SETTLE_DAMPING), so that fluid at rest in its
        container finds the particles' own equilibrium (the free-surface layers move by a
        fraction of a spacing); the clock then starts at 0 from that state, at rest.
        Emitters do not run. Returns the steps taken."""
        duration = self.scene["time.settle"]
        if duration <= 0 or self.steps or self.frames or self.settle_steps:
            return 0
        s = self.stepper
        t, steps = 0.0, 0
        rule = lambda a2, v2: min(self._dt_rule(a2, v2), duration - t + 1e-300)  # noqa: E731
        self.next_frame = math.inf  # (no frame time to land on)
        while t < duration * (1 - 1e-12):
            self._collapse = None
            dt, nbad = s.step(rule)
            t += dt
            steps += 1
            if nbad or self._collapse is not None:
                self.last_dt = dt
                self.unstable = self._diagnose(nbad)
                raise UnstableError("while settling (time.settle): " + self.unstable["message"])
            s.vel[:, :s.n] *= self.SETTLE_DAMPING
            if poll is not None:
                poll()
        s.vel[:, :s.n] = 0.0
        s.stale = True  # (step 0 builds the lists, as a run without settling does)
        self.next_frame = 0.0
        self.settle_steps = steps
        return steps

    SOLVER_STATS = ("iterations", "divergence_iterations", "density_error", "divergence_error")

    def solver_stats(self) -> dict | None:
        """A pressure-solving scheme's means over the steps since the last frame (dfsph.py):
        iterations of the constant-density and the divergence solves, and their final errors
        (fractions of rho0); None for a scheme without solves."""
        if self.stepper.scheme.name == "wcsph":
            return None
        k = max(self._solver_steps, 1)
        return dict(zip(self.SOLVER_STATS, (self._solver_sum / k).tolist()))

    def _frame(self, writer, failed: bool = False) -> None:
        if not failed:
            self.frames += 1
            self.next_frame = self.frames * self.scene["output.interval"]
            # the next step rebuilds the neighbour lists, as a --resume from this frame's
            # checkpoint will, so the two stay bit for bit equal
            self.stepper.stale = True
        if writer is None:
            return
        t0 = time.perf_counter()
        writer.write_frame(self, failed=failed)
        self.wall_output += time.perf_counter() - t0
        self._solver_sum[:] = 0.0
        self._solver_steps = 0

    # -- exact state for checkpoints and --resume ---------------------------
    def get_state(self) -> dict:
        s, n = self.stepper, self.stepper.n
        meta = [self.time, self.steps, n, self.frames, self.next_frame, self.next_id]
        for e in self.emitters:
            meta += e.get_state()
        st = dict(pos=s.pos[:, :n].copy(), vel=s.vel[:, :n].copy(), ids=s.ids[:n].copy(),
                  meta=np.array(meta, np.float64))
        if self.choices.continuity:  # the densities, then the dt their next advance takes
            st["rho"] = np.append(s.rho[:n], s.prm[L.DT_LAST]).astype(s.dtype)
        if s.carried:  # what the scheme carries over steps (dfsph: its solves' warm start)
            st["carried"] = np.concatenate([a[:, :n] for a in s.carried])
        return st

    def set_state(self, st: dict) -> None:
        s = self.stepper
        meta = st["meta"]
        n = int(meta[2])
        s.n = n
        s.pos[:, :n], s.vel[:, :n], s.ids[:n] = st["pos"], st["vel"], st["ids"]
        k = 0
        for a in s.carried:
            a[:, :n] = st["carried"][k:k + a.shape[0]]
            k += a.shape[0]
        s.stale = True
        s.moved2 = math.inf
        s.summed = False  # (continuity: the densities start again from their kernel sum ...)
        if self.choices.continuity and "rho" in st and len(st["rho"]) == n + 1:
            s.rho[:n] = st["rho"][:n]  # (... unless the checkpoint holds them)
            s.prm[L.DT_LAST] = st["rho"][n]
            s.summed = True
        self.time, self.steps, self.frames = float(meta[0]), int(meta[1]), int(meta[3])
        self.next_frame, self.next_id = float(meta[4]), int(meta[5])
        self._energy = None  # the energy watch takes its reference anew
        for k, e in enumerate(self.emitters):
            e.set_state(meta[6 + 2 * k: 8 + 2 * k])
        if self.probes is not None:  # the next sample: the first after the checkpoint's time
            self.probes.restart(self.time)

    def phase_times(self) -> dict:
        return dict(self.stepper.phase_time, output=self.wall_output)


__all__ = ["Simulation", "DtLimits"]
