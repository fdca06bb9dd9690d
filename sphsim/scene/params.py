"""The one table of every scene parameter.

Each row declares a parameter once: its table, key, type, unit, default,
allowed range or choices, and a one-line meaning. The loader (scene.py),
the validation, the `--set table.key=value` overrides and the generated
reference page (docs/parameters.md, `sphsim params`) all read this table.

Units: SI throughout. In 2D, "volume" is area and density is kg/m^2; a
"dim-vector" has `scene.dim` components (x, y[, z]); y is up by default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..physics.diffusion import DIFFUSION
from ..physics.eos import EOS
from ..physics.kernels import GRADIENT_CHOICES, KERNELS
from ..physics.pressure import PRESSURE_FORMS
from ..physics.viscosity import VISCOSITIES


def _titles(registry) -> str:
    """'name' (title); ... for every entry of a registry (the choices' meanings)."""
    return "; ".join(f"'{e.name}', {e.title}" for e in registry)

REQUIRED = object()  # marker: no default, the scene must give it
# Every number a scene gives is at most this in size (SI units), whatever its own range:
# products and squares of such numbers (c^2, rho0 c^2, max_speed x c, positions x gravity)
# stay finite in float64 and float32 instead of overflowing into inf, NaN or an
# OverflowError (found with values of 1e200 and 1e308).
MAX_MAGNITUDE = 1e12
AUTO = None  # marker: default computed from other parameters (documented)


@dataclass(frozen=True)
class Param:
    table: str
    key: str
    kind: str  # "float", "int", "bool", "str", "vec" (dim floats), "list[str]", "bools" (dim bools)
    unit: str
    default: Any
    meaning: str
    lo: float | None = None  # inclusive lower bound (numbers, vector components)
    hi: float | None = None  # inclusive upper bound
    choices: tuple | None = None
    lo_open: bool = False  # lower bound exclusive

    @property
    def name(self) -> str:
        return f"{self.table}.{self.key}"

    def range_text(self) -> str:
        if self.choices:
            return " | ".join(str(c) for c in self.choices)
        if self.lo is None and self.hi is None:
            return "any"
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        return f"{'(' if self.lo_open else '['}{lo}, {hi}]"

    def default_text(self) -> str:
        if self.default is REQUIRED:
            return "required"
        if self.default is AUTO:
            return "auto"
        if isinstance(self.default, str):
            return f'"{self.default}"'
        if isinstance(self.default, bool):
            return str(self.default).lower()
        return str(self.default)


P = Param
FIELDS = ("position", "velocity", "density", "pressure", "id")

# Tables that appear once ([table]) and tables that repeat ([[table]]).
SINGLE_TABLES = ("scene", "domain", "gravity", "fluid", "kernel", "eos", "density", "forces",
                 "viscosity", "solver", "time", "output", "watch", "probes")
ARRAY_TABLES = ("block", "emitter", "obstacle", "probe", "gauge", "force")
PROBE_FIELDS = {"pressure": "Pa", "density": "kg/m^dim", "speed": "m/s", "velocity_x": "m/s",
                "velocity_y": "m/s", "velocity_z": "m/s"}  # (the sweep's probe fields too)

PARAMS: tuple[Param, ...] = (
    # scene
    P("scene", "name", "str", "-", "", "Free-text name of the scene, stored in the output."),
    P("scene", "dim", "int", "-", 3, "Spatial dimension; a 2D scene runs 2D kernels.", choices=(2, 3)),
    P("scene", "precision", "str", "-", "float64", "Floating-point type of the solver state.",
      choices=("float32", "float64")),
    # domain
    P("domain", "lo", "vec", "m", AUTO, "Low corner of the wall box (default: all zeros)."),
    P("domain", "hi", "vec", "m", REQUIRED, "High corner of the wall box."),
    P("domain", "walls", "str", "-", "mirror",
      "Wall model: 'mirror' adds ghost particles mirrored across each wall (full kernel support, "
      "correct wall pressure); 'reflect' is the paper's velocity reflection only.",
      choices=("mirror", "reflect")),
    P("domain", "slip", "str", "-", "free",
      "Ghost velocity for 'mirror' walls: 'free' mirrors the normal component (free slip), "
      "'no' reverses the whole velocity (no slip).", choices=("free", "no")),
    P("domain", "restitution", "float", "-", 0.5,
      "Fraction of the normal velocity kept when a particle is reflected by a wall or obstacle "
      "(1 = elastic, 0 = fully damped).", lo=0.0, hi=1.0),
    P("domain", "periodic", "bools", "-", AUTO,
      "Per axis: true makes that axis periodic (no walls on it). Default: all false."),
    # gravity
    P("gravity", "g", "vec", "m/s^2", AUTO, "Gravity vector (default: -9.81 along y)."),
    # fluid
    P("fluid", "rest_density", "float", "kg/m^dim", AUTO,
      "Rest density rho0 (default 1000, or, when fluid.mass is given, the density of the "
      "initial lattice: mass x the kernel sum over the lattice).", lo=0.0, lo_open=True),
    P("fluid", "spacing", "float", "m", REQUIRED,
      "Lattice spacing of the initial particles (1 micrometre to 1 km: outside that the "
      "kernel constants, h^-9, overflow or vanish in float32).", lo=1e-6, hi=1e3),
    P("fluid", "mass", "float", "kg", AUTO,
      "Mass of each particle (default: the mass at which the initial lattice has exactly the "
      "rest density, rest_density / kernel sum over the lattice, within a few % of "
      "rest_density * spacing^dim).", lo=0.0, lo_open=True),
    P("fluid", "h", "float", "m", AUTO,
      "Smoothing radius h: kernel support, neighbour radius (default h_ratio * spacing; "
      "above 1 and at most 6 x the spacing, as h_ratio; at most 6 km).", lo=1e-6, hi=6e3),
    P("fluid", "h_ratio", "float", "-", 2.0, "h / spacing, used when fluid.h is not given "
      "(above 1: the kernels vanish at r = h, so at 1 the lattice has no neighbours).",
      lo=1.0, hi=6.0, lo_open=True),
    P("fluid", "particle_radius", "float", "m", AUTO,
      "Radius to draw particles with (default spacing / 2); display only.", lo=0.0, lo_open=True),
    # kernel
    P("kernel", "density", "str", "-", "wendland",
      "Density kernel W, support radius h (q = r/h): " + _titles(KERNELS) + ". Wendland's C2 "
      "is free of the pairing instability (the default; docs/stability.md); 'paper16' is the "
      "paper's eq. 10 exactly as printed (not normalised). Constants and references: "
      "docs/physics.md.", choices=KERNELS.names()),
    P("kernel", "gradient", "str", "-", "density",
      "Pressure-gradient kernel: 'density', the gradient of the density kernel (the only choice "
      "whose pressure force conserves energy; see docs/stability.md); Mueller's 'spiky', "
      "grad W = -45/(pi h^6) (h-r)^2 r_hat (3D), which with poly6 densities creates energy in "
      "violent flows and is unstable at h_ratio >= 2.5; or 'spiky_paper', the paper's eq. 15 "
      "with (h-r)^3.", choices=GRADIENT_CHOICES),
    P("kernel", "normalise", "bool", "-", True,
      "Divide the pressure-gradient kernel by its sum over the resting lattice, "
      "G = -sum_j V y_j dW/dy (0.94 in 2D and 0.95 in 3D at h = 2 spacings with Wendland C2; "
      "1 in the continuum limit): the discrete pressure gradient is then exact on the lattice, "
      "and a resting column holds the hydrostatic pressure (docs/validation.md), as the "
      "Morris viscosity is normalised on it. false: the kernel as written (the paper's)."),
    P("kernel", "skin", "float", "-", 0.15,
      "Verlet skin, as a fraction of h: the neighbour list holds the pairs closer than "
      "(1 + skin) h and is rebuilt (grid, sort, search) only once two particles may have "
      "moved skin h relative to each other since the last build (docs/physics.md), or after "
      "a frame is written; in between each step "
      "recomputes distances over the list. Results equal to round-off for any skin; 0 searches "
      "every step (the paper's scheme). Larger skins rebuild less often but hold longer lists.",
      lo=0.0, hi=1.0),
    # eos
    P("eos", "model", "str", "-", "tait",
      "Equation of state: 'linear' p = k (rho - rho0) (the paper's eq. 11), or 'tait' "
      "p = B ((rho/rho0)^gamma - 1), B = rho0 c^2 / gamma.", choices=EOS.names()),
    P("eos", "k", "float", "m^2/s^2", AUTO,
      "Stiffness of the linear EOS (p [Pa] = k [m^2/s^2] * (rho - rho0) [kg/m^3]; sound speed "
      "sqrt(k)). Default sound_speed^2.", lo=0.0, lo_open=True),
    P("eos", "sound_speed", "float", "m/s", AUTO,
      "Speed of sound c (Tait), default 10 * sqrt(2 |g| H) with H the fluid height.",
      lo=0.0, lo_open=True),
    P("eos", "gamma", "float", "-", 7.0, "Tait exponent.", lo=1.0, hi=10.0),
    P("eos", "clamp_negative", "bool", "-", True,
      "Clamp negative pressure to zero. The summed density of a free-surface particle is "
      "0.7-0.75 rho0 (its kernel is cut off), so without the clamp the surface is under a "
      "large tension and a fluid at rest tears itself apart (docs/stability.md); false "
      "only for a fluid without a free surface."),
    # density
    P("density", "method", "str", "-", "summation",
      "How the density is found: 'summation', the kernel sum over the neighbours (the "
      "paper's; a free-surface particle's is 0.7-0.75 rho0); or 'continuity', "
      "drho_i/dt = sum_j m v_ij . grad_i W_ij (+ density.diffusion), integrated with the "
      "velocities (started from the summed density), so density diffusion can damp the "
      "pressure noise.", choices=("summation", "continuity")),
    P("density", "diffusion", "str", "-", "none",
      "Density diffusion added to drho/dt (density.method = 'continuity' only): "
      + _titles(DIFFUSION) + ". D_i = 2 delta h c sum_j d_ij |grad W_ij| / r_ij m / rho_j "
      "over the real neighbours (physics/diffusion.py).", choices=DIFFUSION.names()),
    P("density", "delta", "float", "-", 0.1,
      "Coefficient delta of the density diffusion (0.1 is the usual value).", lo=0.0, hi=1.0),
    # forces
    P("forces", "pressure", "str", "-", "variational",
      "Form of the pressure force: 'variational', a_i = -sum_j m (p_i/rho_i^2 + p_j/rho_j^2) "
      "grad W_ij, the gradient of the elastic energy with summed densities, so it conserves "
      "energy (Monaghan 1992; Price 2012); or 'sum', -sum_j m (p_i + p_j)/(rho_i rho_j) grad "
      "W_ij (sphsim 0.1's form; with the paper's k halved, the paper's eq. 13), which creates "
      "energy in sloshing flows (docs/stability.md).", choices=PRESSURE_FORMS.names()),
    # viscosity
    P("viscosity", "model", "str", "-", "none",
      "Viscosity: 'none'; 'mueller', the paper's eqs. 17-18 with the viscosity Laplacian, "
      "coefficient epsilon; 'morris', Morris et al. 1997 with kinematic viscosity nu "
      "(converges to the Navier-Stokes viscous term).", choices=VISCOSITIES.names()),
    P("viscosity", "epsilon", "float", "Pa s", 0.0,
      "Coefficient epsilon of the 'mueller' viscosity (a dynamic viscosity; see docs/physics.md "
      "for its mapping to nu).", lo=0.0),
    P("viscosity", "nu", "float", "m^2/s", 0.0, "Kinematic viscosity of the 'morris' model.", lo=0.0),
    P("viscosity", "alpha", "float", "-", 0.1,
      "Artificial viscosity (Monaghan 1992), added to any model: a_i += -sum_j m Pi_ij grad W_ij "
      "between approaching particles (v_ij . r_ij < 0), Pi_ij = (-alpha c mu_ij + beta "
      "mu_ij^2) / rho_ij, mu_ij = h v_ij . r_ij / (r_ij^2 + 0.01 h^2). The standard "
      "dissipation of weakly compressible SPH: it damps the acoustic noise and the slow "
      "instability of a resting free surface (docs/stability.md); 0.01-0.1 for free-surface "
      "flows. 0 (with beta 0) leaves the term out of the compiled step.", lo=0.0, hi=10.0),
    P("viscosity", "beta", "float", "-", 0.0,
      "Quadratic coefficient of the artificial viscosity (for shocks; usually 0, or 2 alpha "
      "in gas dynamics). With beta > 0 the sound limit of the time step counts 1.2 beta "
      "|v|max too.", lo=0.0, hi=10.0),
    # solver
    P("solver", "scheme", "str", "-", "wcsph",
      "Time-stepping scheme: 'wcsph', weakly compressible (the pressure of the equation of "
      "state, a step bound to the speed of sound); 'dfsph', divergence-free SPH (Bender & "
      "Koschier 2015, 2017: the pressure solved for so that the density stays at rest density "
      "and the velocity field divergence-free, a step bound to the flow speed, solver.cfl; the "
      "[eos] table then only sets the watch's speed limit). dfsph is experimental: a resting "
      "tank does not yet stay at rest and a dam break goes unstable at the wall impact "
      "(docs/dfsph.md).",
      choices=("wcsph", "dfsph")),
    P("solver", "density_tolerance", "float", "%", 0.05,
      "DFSPH: the constant-density solve iterates until the mean compression of the "
      "predicted densities, mean max(rho*/rho0 - 1, 0), is at most this many percent.",
      lo=1e-6, hi=10.0),
    P("solver", "divergence_tolerance", "float", "%", 0.1,
      "DFSPH: the divergence-free solve iterates until the mean density change its "
      "remaining divergence would make over a step at the flow limit, mean max(drho/dt, 0) "
      "dt / rho0, is at most this many percent.", lo=1e-6, hi=10.0),
    P("solver", "min_iterations", "int", "-", 2,
      "DFSPH: iterations the constant-density solve makes at least.", lo=1, hi=1000),
    P("solver", "max_iterations", "int", "-", 100,
      "DFSPH: iterations each solve may make; a constant-density solve still above its "
      "tolerance after them stops the run as unstable (exit 3).", lo=1, hi=100000),
    P("solver", "cfl", "float", "-", 0.4,
      "DFSPH: CFL factor of its time step on the flow speed, dt = cfl (h/2) / |v|max (and "
      "cfl sqrt((h/2) / |a|max), cfl (h/2)^2 / nu), at most time.dt_max.",
      lo=0.0, hi=1.0, lo_open=True),
    # time
    P("time", "duration", "float", "s", REQUIRED, "Scene time to simulate.", lo=0.0, lo_open=True),
    P("time", "settle", "float", "s", 0.0,
      "Scene time to settle the start before t = 0: steps with the velocities damped (x 0.98 "
      "after each), so fluid at rest in its container finds the particles' own equilibrium "
      "and then stays at rest (without it the free-surface layers of a resting tank move by "
      "mm/s for seconds; docs/stability.md). Only for fluid that is at rest in its "
      "container: a column meant to collapse collapses while settling. Emitters wait.",
      lo=0.0, hi=1e3),
    P("time", "dt", "float", "s", 0.0,
      "Fixed time step; 0 means adaptive (CFL) stepping.", lo=0.0),
    P("time", "cfl", "float", "-", 0.25,
      "CFL factor for the sound, force and viscosity limits of the adaptive step "
      "(also used to report the limits of a fixed step).", lo=0.0, hi=1.0, lo_open=True),
    P("time", "dt_min", "float", "s", 1e-7,
      "Smallest adaptive step; if the CFL limit falls below it the run stops as unstable.",
      lo=0.0, lo_open=True),
    P("time", "dt_max", "float", "s", 1e-2, "Largest adaptive step.", lo=0.0, lo_open=True),
    # output
    P("output", "path", "str", "-", "out.h5", "Output HDF5 file (relative to the working folder)."),
    P("output", "interval", "float", "s", 0.02, "Scene time between frames.", lo=0.0, lo_open=True),
    P("output", "fields", "list[str]", "-", ("position", "velocity", "density", "pressure", "id"),
      "Fields written per frame (position is always written).", choices=FIELDS),
    P("output", "precision", "str", "-", "float32", "Floating-point type of the stored fields.",
      choices=("float32", "float64")),
    P("output", "compression", "str", "-", "gzip", "HDF5 compression filter.",
      choices=("gzip", "lzf", "none")),
    P("output", "level", "int", "-", 1,
      "gzip level. Particle fields compress little at any level (the dam break: zlib's "
      "level 4 makes a 1.3 % smaller file than its level 1 and costs 20 % more writer "
      "time); levels 1-3 use ISA-L's deflate, about 10x faster, for frames that fill whole "
      "chunks (docs/output-format.md).", lo=0, hi=9),
    # watch
    P("watch", "max_speed", "float", "-", 3.0,
      "Stop when a particle is faster than this many sound speeds.", lo=0.0, lo_open=True),
    P("watch", "max_density_ratio", "float", "-", 3.0,
      "Stop when a density exceeds this many rest densities.", lo=1.0, lo_open=True),
    P("watch", "max_energy_growth", "float", "-", 0.25,
      "Stop when the total energy (kinetic + potential + elastic) exceeds its start, plus what "
      "emitters bring in, by this fraction (checked every 10 steps): the scheme is creating "
      "energy, an explosion the speed and density limits may miss. 0 turns it off.", lo=0.0),
    # probes: [probes], [[probe]], [[gauge]], [[force]] (docs/probes.md)
    P("probes", "rate", "float", "1/s", 0.0,
      "Samples per second of scene time of every [[probe]], [[gauge]] and [[force]], written "
      "to the output's /probes group (each frame flushes them); 0 samples after every step.",
      lo=0.0, hi=1e9),
    P("probe", "name", "str", "-", REQUIRED,
      "Name of the probe (letters, digits, _ . -; unique among probes, gauges and forces): its "
      "dataset /probes/NAME and its CSV column."),
    P("probe", "field", "str", "-", "pressure",
      "What it samples, the Shepard-normalised kernel average of the particles' values "
      "(sum_j V_j W_ij f_j / sum_j V_j W_ij, V_j = m / rho_j; wall ghosts included for "
      "pressure and density): pressure [Pa], density [kg/m^dim], speed or a velocity "
      "component [m/s]. Where the fluid fraction sum_j V_j W_ij is below 0.5 (dry) pressure "
      "reads 0 and the others NaN.", choices=tuple(PROBE_FIELDS)),
    P("probe", "at", "vec", "m", REQUIRED,
      "The sensor's position, inside the domain. A sensor within half a spacing of a wall "
      "(on it, as a pressure transducer is) samples half a spacing into the fluid from the "
      "wall on that axis: the kernel average is one-sided at a wall (docs/probes.md)."),
    P("gauge", "name", "str", "-", REQUIRED,
      "Name of the water-level gauge (unique among probes, gauges and forces)."),
    P("gauge", "at", "vec", "m", REQUIRED,
      "A point of the gauge's vertical line (its component along gravity is not used): the "
      "gauge reads the height [m, from domain.lo along -gravity] of the highest point of the "
      "line where the fluid fraction sum_j V_j W_ij crosses 0.5, sampled every quarter spacing."),
    P("force", "name", "str", "-", REQUIRED,
      "Name of the wall patch whose pressure force is integrated (unique among probes, "
      "gauges and forces)."),
    P("force", "lo", "vec", "m", REQUIRED,
      "Low corner of the patch: a rectangle (a segment in 2D) on a wall of the domain, so lo "
      "and hi are equal on the wall's axis and that coordinate is the wall's."),
    P("force", "hi", "vec", "m", REQUIRED,
      "High corner of the patch. The force [N; N/m in 2D] is the integral of the sampled "
      "pressure (as a [[probe]]'s, half a spacing into the fluid) over the patch, on cells of "
      "one spacing, pointing out of the fluid into the wall."),
    # block: [[block]]
    P("block", "lo", "vec", "m", REQUIRED, "Low corner of a box filled with particles on a lattice."),
    P("block", "hi", "vec", "m", REQUIRED, "High corner of the box."),
    P("block", "velocity", "vec", "m/s", AUTO, "Initial velocity (default zero)."),
    P("block", "jitter", "float", "-", 0.0,
      "Random displacement of each particle, as a fraction of the spacing.", lo=0.0, hi=0.5),
    P("block", "seed", "int", "-", 0, "Seed of the jitter.", lo=0),
    P("block", "hydrostatic", "bool", "-", True,
      "Start a block that rests on the floor (its low face on the domain's, along gravity) "
      "with no velocity at hydrostatic equilibrium: each layer compressed to the density "
      "whose pressure (eos) is the weight above it, as a column at rest before its release. "
      "false: the plain lattice at rest density, which first sinks and rings."),
    # emitter: [[emitter]]
    P("emitter", "position", "vec", "m", REQUIRED, "Centre of the nozzle."),
    P("emitter", "direction", "vec", "-", REQUIRED, "Direction of the stream (normalised)."),
    P("emitter", "speed", "float", "m/s", REQUIRED, "Speed of emitted particles.", lo=0.0, lo_open=True),
    P("emitter", "radius", "float", "m", REQUIRED, "Nozzle radius (half-width in 2D).", lo=0.0,
      lo_open=True),
    P("emitter", "rate", "float", "1/s", 0.0,
      "Particles emitted per second; 0 means the rate at which the stream enters at rest density "
      "(one nozzle layer every spacing/speed seconds).", lo=0.0),
    P("emitter", "start", "float", "s", 0.0, "Time the stream starts.", lo=0.0),
    P("emitter", "stop", "float", "s", MAX_MAGNITUDE, "Time the stream stops (default: never).", lo=0.0),
    P("emitter", "max_particles", "int", "-", 10000, "Most particles this emitter adds.", lo=0,
      hi=100_000_000),
    # obstacle: [[obstacle]]
    P("obstacle", "lo", "vec", "m", REQUIRED, "Low corner of a box that particles bounce off."),
    P("obstacle", "hi", "vec", "m", REQUIRED, "High corner of the box."),
)

BY_NAME: dict[str, Param] = {p.name: p for p in PARAMS}


def table_params(table: str) -> list[Param]:
    return [p for p in PARAMS if p.table == table]


def reference_markdown() -> str:
    """The parameter reference page (docs/parameters.md), generated from PARAMS."""
    lines = [
        "# Scene parameters",
        "",
        "Generated from `sphsim/scene/params.py` by `sphsim params --markdown`; do not edit by hand.",
        "",
        "A scene is a TOML file. Tables `[scene]`, `[domain]`, `[gravity]`, `[fluid]`, `[kernel]`,",
        "`[eos]`, `[density]`, `[forces]`, `[viscosity]`, `[solver]`, `[time]`, `[output]`, `[watch]` and",
        "`[probes]` appear once;",
        "`[[block]]`, `[[emitter]]`, `[[obstacle]]`, `[[probe]]`, `[[gauge]]` and `[[force]]` may",
        "repeat. Any parameter can be overridden on the command line with",
        "`--set table.key=value` (for repeated tables `--set block.0.lo=[0,0,0]`).",
        "Unknown keys are rejected. 'dim-vector' values have `scene.dim` components; y is up.",
        f"Every number is finite and at most {MAX_MAGNITUDE:g} in size (SI units), whatever its range.",
        "",
    ]
    for table in SINGLE_TABLES + ARRAY_TABLES:
        head = f"[[{table}]]" if table in ARRAY_TABLES else f"[{table}]"
        lines += [f"## `{head}`", "", "| key | type | unit | default | range | meaning |",
                  "|---|---|---|---|---|---|"]
        for p in table_params(table):
            kind = {"vec": "dim-vector", "bools": "dim bools"}.get(p.kind, p.kind)
            cells = [f"`{p.key}`", kind, p.unit, p.default_text(), p.range_text(), p.meaning]
            # a bare | would split the cell (choices read "linear | tait")
            lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        lines.append("")
    return "\n".join(lines)
