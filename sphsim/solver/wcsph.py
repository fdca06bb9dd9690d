"""The weakly compressible scheme (WCSPH, after Mueller et al. 2003 and the paper): its
phases, the passes that compute them, and its time step, bound to the speed of sound.

A step: the neighbour lists (rebuilt only when they may miss a pair), the summed density
(or, with density.method = "continuity", the density integrated from drho/dt, which the
force pass sums with the pair forces, with the density diffusion chosen) and the pressure
of the equation of state, the pair forces (pressure, artificial and
physical viscosity) and gravity, then symplectic Euler, walls and the watch. The
production step fuses them into four passes (lists, density, forces, update); the phased
step runs each phase alone (`sphsim bench`'s breakdown).
"""

from __future__ import annotations

import math

from . import density, forces, integrator, search
from . import layout as L
from .scheme import DtLimits, Phase, Scheme, Step


class WCSPH(Scheme):
    name = "wcsph"
    title = "weakly compressible SPH: the pressure of an equation of state, explicit steps"
    phases = (
        Phase("lists", "the grid, the sort by cell and the neighbour search (when the lists "
              "may miss a pair)", "lists"),
        Phase("density", "the kernel sum over the lists", "density"),
        Phase("pressure", "the equation of state", "density"),
        Phase("pressure_force", "the pressure force", "forces"),
        Phase("viscosity_force", "the artificial and the physical viscosity", "forces"),
        Phase("gravity", "gravity, and the largest |a| and |v| for the time step", "forces"),
        Phase("update", "symplectic Euler", "update"),
        Phase("walls", "walls, obstacles, periodic axes, and the displacements the lists' "
              "skin test needs", "update"),
        Phase("watch", "the stability watch's flags", "update"),
    )

    def compile(self, ch: L.Choices, phased: bool) -> dict:
        viscous = ch.viscosity != "none" or ch.artificial != "none"
        passes = {"search": search.build_search_pass(ch),
                  "density": density.build_density_pass(ch, with_pressure=not phased)}
        if ch.continuity:  # the densities' start: a kernel sum, once
            passes["density_sum"] = density.build_density_pass(ch, True, summation=True)
        if phased:
            passes["pressure"] = density.build_pressure_pass(ch)
            passes["pressure_force"] = forces.build_force_pass(ch, True, False, False)
            if viscous:
                passes["viscosity_force"] = forces.build_force_pass(ch, False, True, True)
            (passes["kick_drift"], passes["walls"],
             passes["watch"]) = integrator.build_phase_passes(ch)
        else:
            passes["forces"] = forces.build_force_pass(ch, True, viscous, False, gravity=True)
            passes["update"] = integrator.build_update_pass(ch)
        return passes

    def run(self, phased: bool) -> dict:
        if phased:
            return {"lists": lists, "density": density_only, "pressure": pressure,
                    "pressure_force": pressure_force, "viscosity_force": viscosity_force,
                    "gravity": gravity, "update": kick_drift, "walls": walls, "watch": watch}
        return {"lists": lists, "density": density_and_pressure, "forces": all_forces,
                "update": update_walls_watch}

    def dt_limits(self, sim, amax2: float, vmax2: float) -> DtLimits:
        """The CFL limits [s] (sim: the Simulation, for h, c, the CFL factor, the viscosity):
        sound cfl (h/2) / (c + |v|max) (Monaghan 1992's with the quadratic artificial
        viscosity: its signal speed 1.2 beta |v| too), force cfl sqrt((h/2) / |a|max),
        viscosity cfl (h/2)^2 / nu."""
        hh = 0.5 * sim.h
        sound = sim.cfl * hh / (sim.c + math.sqrt(vmax2) * (1 + 1.2 * sim.av_beta))
        force = sim.cfl * math.sqrt(hh / math.sqrt(amax2)) if amax2 > 0 else math.inf
        visc = sim.cfl * hh * hh / sim.nu_est if sim.nu_est > 0 else math.inf
        return DtLimits(sound, force, visc)


# -- what each unit of a step runs (fn(stepper, step)) -----------------------

def lists(s, st: Step) -> None:
    """The grid, the sort and the search, when the lists are stale."""
    st.build = s.stale
    if st.build:
        s.build_lists()


def density_and_pressure(s, st: Step) -> None:
    if s.ch.continuity and not s.summed:  # (the integrated densities' start)
        s.passes["density_sum"](s.particles, s.lists, s.n, s.prm)
        s.summed = True
        return
    s.passes["density"](s.particles, s.lists, s.n, s.prm)


density_only = density_and_pressure  # (the phased density pass is built without the pressure)


def pressure(s, st: Step) -> None:
    s.passes["pressure"](s.particles, s.n, s.prm)


def all_forces(s, st: Step) -> None:
    a2, v2 = s.passes["forces"](s.particles, s.lists, s.n, s.prm, s.tmax)
    st.dt = st.dt_rule(float(a2), float(v2))


def pressure_force(s, st: Step) -> None:
    s.passes["pressure_force"](s.particles, s.lists, s.n, s.prm, s.tmax)


def viscosity_force(s, st: Step) -> None:
    if "viscosity_force" in s.passes:
        s.passes["viscosity_force"](s.particles, s.lists, s.n, s.prm, s.tmax)


def gravity(s, st: Step) -> None:
    a2, v2 = forces.gravity_pass(s.particles, s.n, s.prm)
    st.dt = st.dt_rule(float(a2), float(v2))


def update_walls_watch(s, st: Step) -> None:
    st.nbad = s.note_motion(s.passes["update"](s.particles, s.lists.at_build, s.n,
                                               s.dtype.type(st.dt), s.prm, s.obst, s.upart))
    s.prm[L.DT_LAST] = st.dt  # (the continuity equation's next density update)


def kick_drift(s, st: Step) -> None:
    s.passes["kick_drift"](s.particles, s.n, s.dtype.type(st.dt))
    s.prm[L.DT_LAST] = st.dt


def walls(s, st: Step) -> None:
    s.passes["walls"](s.particles, s.lists.at_build, s.n, s.prm, s.obst, s.upart)


def watch(s, st: Step) -> None:
    st.nbad = s.note_motion(s.passes["watch"](s.particles, s.n, s.prm, s.upart))
