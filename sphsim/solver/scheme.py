"""A scheme is a declared sequence of phases.

Each phase is one piece of the step (the density, the pressure force, the update, ...),
named once here, in the order a step runs them. Phases that the production step computes
inside one compiled pass share a `group` (for WCSPH the pressure is computed in the density
pass, the viscosity and gravity in the force pass, the walls and the watch in the update
pass); `sphsim bench`'s phased step runs each phase as a pass of its own, for a
per-phase breakdown. Both steps, and every name the bench prints, come from the one
declaration: a scheme's `units(phased)` are the names of what a step times, and its
`run` table maps each to the function that runs it on a stepper.

A new scheme is a new declaration, its own passes, and its own time-step rule
(`dt_limits`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Phase:
    name: str
    meaning: str
    group: str  # the production step's pass that computes it


@dataclass(frozen=True)
class DtLimits:
    """A scheme's time-step limits [s] (the smallest is the step)."""

    sound: float  # s: cfl (h/2) / (c + |v|max) (the acoustic limit of a compressible scheme)
    force: float  # s: cfl sqrt((h/2) / |a|max)
    viscosity: float  # s: cfl (h/2)^2 / nu (inf without viscosity)
    flow: float = math.inf  # s: cfl (h/2) / |v|max (an incompressible scheme's, dfsph.py)

    def smallest(self) -> float:
        return min(self.sound, self.force, self.viscosity, self.flow)


class Scheme:
    """The interface of a scheme (wcsph.WCSPH, dfsph.DFSPH): its phases, the passes it
    compiles for a set of choices, what each unit of a step runs, and its time step."""

    name = ""
    title = ""
    phases: tuple[Phase, ...] = ()

    def groups(self) -> tuple[str, ...]:
        """The production step's passes, in order (the phases' groups)."""
        out: list[str] = []
        for p in self.phases:
            if p.group not in out:
                out.append(p.group)
        return tuple(out)

    def units(self, phased: bool) -> tuple[str, ...]:
        """What a step times, in order: each phase (phased) or each group."""
        return tuple(p.name for p in self.phases) if phased else self.groups()

    def meaning(self, unit: str) -> str:
        """A unit's meaning: a phase's, or a group's phases."""
        for p in self.phases:
            if p.name == unit:
                return p.meaning
        return ", ".join(p.name for p in self.phases if p.group == unit)

    def compile(self, ch, phased: bool) -> dict:
        """The compiled passes for these choices (name -> jitted function)."""
        raise NotImplementedError

    def run(self, phased: bool) -> dict:
        """unit -> fn(stepper, step) running it (step: the Step of the step in progress)."""
        raise NotImplementedError

    def dt_limits(self, sim, amax2: float, vmax2: float) -> DtLimits:
        raise NotImplementedError

    def allocate(self, s) -> None:
        """The arrays the scheme keeps on a stepper s beyond state.py's; s.carried: those of
        them, (k, capacity) each, that follow the particles through a list build's reorder."""
        s.carried = ()


class Step:
    """What one step's units hand on to the next: whether the lists are rebuilt, the
    maxima of |a|^2 and |v|^2 the forces found, the time step chosen, and how many
    particles the watch flagged."""

    __slots__ = ("dt_rule", "build", "amax2", "vmax2", "dt", "nbad")

    def __init__(self, dt_rule):
        self.dt_rule = dt_rule
        self.build = False
        self.amax2 = 0.0
        self.vmax2 = 0.0
        self.dt = 0.0
        self.nbad = 0
