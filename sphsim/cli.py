"""The `sphsim` command line: a thin layer over the Python API."""

from __future__ import annotations

import os
import shlex
import signal
import sys
import time
from pathlib import Path

import click

from .version import __version__
from .console import HELP, fail, friendly, human_bytes, note, shown
from .errors import InputError, OutputError, UnstableError


def set_threads(threads: int | None) -> None:
    if threads is None:
        return
    import numba

    if not 1 <= threads <= numba.config.NUMBA_NUM_THREADS:
        raise InputError(f"--threads {threads}: this machine allows 1..{numba.config.NUMBA_NUM_THREADS}")
    numba.set_num_threads(threads)


def compiling_note(sim) -> None:
    """Say so (on stderr) when the first pass will compile: a cold start is silent for
    tens of seconds otherwise."""
    from .solver import precompile

    if precompile.cold(sim.stepper):
        k = precompile.workers()
        click.echo(f"compiling  the solver for this scene's choices, in {k} process"
                   f"{'es' if k > 1 else ''} (once: numba caches it for later runs)", err=True)


def summary_text(sim, s: dict, out) -> str:
    sc = sim.scene
    r = s["density_ratio"]
    dt_word = "adaptive (CFL)" if s["adaptive"] else "fixed"
    lines = [
        f"scene      {shown(sc.source)}  ({shown(sc['scene.name']) or 'unnamed'}, {sim.dim}D, "
        f"{sc['scene.precision']})",
        f"particles  {s['particles']:,} now, up to {s['capacity']:,}; mass {sc['fluid.mass']:.4g} kg, "
        f"spacing {sc['fluid.spacing']:.4g} m, h {sc['fluid.h']:.4g} m (h/spacing {sc['fluid.h_ratio']:.3g})",
        f"neighbours {s['mean_neighbours']:.1f} per particle (max {s['max_neighbours']}); "
        f"{s['lattice_neighbours']} inside a resting lattice",
        f"density    rho/rho0 mean {r[0]:.4f}, min {r[1]:.4f}, max {r[2]:.4f} "
        f"(rho0 = {sc['fluid.rest_density']:.6g} kg/m^{sim.dim})",
        f"sound      c = {sim.c:.4g} m/s ({sc['eos.model']} EOS)",
        f"dt limits  {'sound' if sc['solver.scheme'] == 'wcsph' else 'flow'} "
        f"{s['dt_sound'] if sc['solver.scheme'] == 'wcsph' else s['dt_flow']:.3g} s, force "
        f"{s['dt_force']:.3g} s, viscosity {s['dt_viscosity']:.3g} s -> dt {s['dt']:.3g} s, "
        f"{dt_word}" + ("" if sc["solver.scheme"] == "wcsph" else f" ({sc['solver.scheme']})"),
        f"output     {shown(Path(out).absolute())}: {s['frames']} frames every {sc['output.interval']:g} s, about "
        f"{human_bytes(s['output_bytes'])} before compression; solver memory "
        f"{human_bytes(s['memory_bytes'])}",
    ]
    if not s["adaptive"] and s["dt"] > min(s["dt_sound"], s["dt_force"], s["dt_viscosity"]):
        lines.append(f"warning    the fixed dt {s['dt']:.3g} s is above the CFL limit; the run may go "
                     "unstable (time.dt = 0 picks the step for you)")
    return "\n".join(lines)


PROGRESS_EVERY = 5.0  # s of wall time between progress lines when stderr is not a terminal


class Progress:
    """Progress on scene time: steps, particles, steps/s, time left. On a terminal a tqdm
    bar; elsewhere (a log file, a pipe, CI) one plain line every PROGRESS_EVERY seconds,
    since a bar's five carriage-return updates a second fill a log (about 2 MB an hour)."""

    def __init__(self, sim, quiet: bool):
        self.sim, self.quiet = sim, quiet
        self.bar = None
        self.lines = not quiet and not _isatty(sys.stderr)
        self.t0 = time.perf_counter()
        self.s0 = sim.steps
        self.time0 = sim.time
        self.last = 0.0 if not self.lines else self.t0
        if not quiet and not self.lines:
            from tqdm import tqdm

            self.bar = tqdm(total=round(sim.scene["time.duration"], 6), unit="s", file=sys.stderr,
                            bar_format="{l_bar}{bar}| {n:.3f}/{total:.3f} s [{elapsed}<{remaining}{postfix}]",
                            initial=round(sim.time, 6), dynamic_ncols=True)

    def __call__(self, sim) -> None:
        if self.quiet:
            return
        now = time.perf_counter()
        if now - self.last < (PROGRESS_EVERY if self.lines else 0.2):
            return
        self.last = now
        sps = (sim.steps - self.s0) / max(now - self.t0, 1e-9)
        if self.lines:
            total = sim.scene["time.duration"]
            rate = (sim.time - self.time0) / max(now - self.t0, 1e-9)  # scene s per wall s
            left = (total - sim.time) / rate if rate > 0 else float("inf")
            click.echo(f"progress   t = {sim.time:.4g} of {total:.4g} s "
                       f"({100 * min(sim.time / total, 1):.0f}%), step {sim.steps}, "
                       f"{sim.n:,} particles, {sps:.0f} steps/s, about {left:.0f} s left", err=True)
            return
        self.bar.n = round(min(sim.time, self.bar.total), 6)
        sv = getattr(sim.stepper, "solver", None)  # a pressure-solving scheme's last step
        its = (f", {sv['iterations']}+{sv['divergence_iterations']} iterations"
               if sv is not None and sim.stepper.scheme.name != "wcsph" else "")
        self.bar.set_postfix_str(f"step {sim.steps}, {sim.n:,} particles, {sps:.0f} steps/s{its}",
                                 refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.n = round(min(self.sim.time, self.bar.total), 6)
            self.bar.close()
            self.bar = None


def _isatty(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


class StopRequest:
    """SIGINT and SIGTERM during a run: the first one is only noted, and the run stops at the
    end of the step it arrives in (check(), called after every step), so the stop never lands
    inside a library's clean-up, where Python ignores the exception (a SIGTERM raised in a
    weakref callback was lost and the run went on to the end); a second one stops at once.
    Simulation.run calls check() after every step (its poll)."""

    def __init__(self):
        self.signal = None
        self.old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(sig) is not signal.SIG_IGN:  # (a background job ignores SIGINT)
                self.old[sig] = signal.signal(sig, self._note)
        return self

    def __exit__(self, *exc):
        for sig, old in self.old.items():
            signal.signal(sig, old)
        return False

    def _note(self, sig, frame):
        if self.signal is not None:
            raise KeyboardInterrupt
        self.signal = sig

    def check(self) -> None:
        if self.signal is not None:
            raise KeyboardInterrupt


class LazyGroup(click.Group):
    """Commands whose modules are heavy (PyVista, matplotlib) load only when used."""

    LAZY = {"render": ("sphsim.viz.render", "render_command"),
            "export": ("sphsim.viz.export", "export_command"),
            "bench": ("sphsim.bench.speed", "bench_command"),
            "sweep": ("sphsim.sweep.command", "sweep_command"),
            "probes": ("sphsim.viz.probes", "probes_command")}
    # their lines in `sphsim --help`, so that listing them imports none of them (the bench
    # module imports numba: `sphsim --help` took 1.3 s)
    SHORT = {"render": "Render a run to a movie, PNG frames, or a still image.",
             "export": "Export a run to VTK files (one per frame) and a ParaView .pvd.",
             "bench": "Time the solver against particle count; --accuracy for the trade.",
             "sweep": "Run a parameter study (a sweep file) on a Dask cluster.",
             "probes": "A run's probes, gauges and wall forces: a table, --csv, --plot."}
    # what each needs beyond the core install (pyproject's extras)
    EXTRAS = {"render": "render", "export": "render", "probes": "plot"}

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(self.LAZY))

    def format_commands(self, ctx, formatter):
        names = self.list_commands(ctx)
        limit = formatter.width - 6 - max(map(len, names))
        rows = [(name, self.SHORT[name] if name in self.LAZY else
                 super(LazyGroup, self).get_command(ctx, name).get_short_help_str(limit))
                for name in names]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)

    def get_command(self, ctx, name):
        if name in self.LAZY:
            import importlib

            mod, attr = self.LAZY[name]
            try:
                return getattr(importlib.import_module(mod), attr)
            except ImportError as e:
                raise click.ClickException(
                    f"`sphsim {name}` needs {getattr(e, 'name', None) or e}, which is not "
                    f"installed: pip install " + (f"'sphsim[{self.EXTRAS[name]}]'" if name in
                                                  self.EXTRAS else "sphsim again")) from None
        return super().get_command(ctx, name)


@click.group(cls=LazyGroup, context_settings=HELP)
@click.version_option(__version__, prog_name="sphsim")
def cli():
    """sphsim: fast, honest SPH fluid simulation.

    Start with `sphsim run` (the built-in dam break), then `sphsim render dambreak.h5`.
    Every command has --help.
    """


@cli.command()
@click.argument("scene", required=False, type=click.Path(dir_okay=True))
@click.option("--out", "-o", "out", type=click.Path(), help="Output HDF5 file (overrides output.path).")
@click.option("--set", "overrides", multiple=True, metavar="TABLE.KEY=VALUE",
              help="Override a scene parameter, e.g. --set fluid.spacing=0.1 (repeatable).")
@click.option("--threads", type=int, help="Numba threads (default: all cores).")
@click.option("--resume", "resume", type=click.Path(),
              help="Continue the run in this HDF5 file (it holds its scene and --set options, so "
                   "SCENE may be left out; only time.duration may change).")
@click.option("--overwrite", is_flag=True, help="Replace an existing output file.")
@click.option("--max-steps", type=int, help="Stop after this many steps (a test run).")
@click.option("--quiet", "-q", is_flag=True, help="No summary or progress bar (errors still print).")
@friendly
def run(scene, out, overrides, threads, resume, overwrite, max_steps, quiet):
    """Simulate SCENE (a TOML file; default: the built-in dam break) and write HDF5.

    Exit status: 0 done, 2 bad input, 3 unstable (the output keeps every frame
    and the failing state), 4 output error, 130 interrupted (resume with --resume).
    Under mpiexec -n N (N > 1) the run is split over the N ranks (docs/scaling.md).
    """
    from . import console
    from .parallel import world

    comm = world()  # None unless launched on several MPI ranks
    root = comm is None or comm.rank == 0
    console.SILENT = not root  # rank 0 says what went wrong, once
    quiet = quiet or not root
    from .io.files import scene_output_path
    from .io.resume import resume as resume_run, scene_of_run
    from .io.writer import Writer, check_output_path
    from .scene.loader import load_scene
    from .solver.simulation import Simulation

    if resume and out and out != resume:
        raise InputError("--resume and --out name different files; --resume continues the file it names")
    if resume and scene is None:
        sc = scene_of_run(resume, list(overrides))  # the file holds its scene and --set options
    else:
        sc = load_scene(scene, list(overrides))
    if max_steps is not None and max_steps < 0:
        raise InputError("--max-steps must be 0 or more")
    path = resume or out or scene_output_path(sc)
    if not resume:
        check_output_path(path, overwrite)
    if comm is None:
        set_threads(threads)
        sim = Simulation(sc)
    else:
        from .parallel.rank import RankSimulation, default_threads, open_output

        set_threads(threads or default_threads(comm))
        sim = RankSimulation(sc, comm)
    if not quiet:
        compiling_note(sim)
    if sc["solver.scheme"] == "dfsph":  # (even with -q: its results are not yet to be trusted)
        note("solver.scheme = 'dfsph' is experimental: a resting tank does not yet stay at rest "
             "and a dam break goes unstable at the wall impact (docs/dfsph.md); 'wcsph' is the "
             "validated scheme")
    info = sim.summary()
    if not quiet:
        click.echo(summary_text(sim, info, path), err=True)
    def open_writer():
        return resume_run(path, sim) if resume else Writer.create(path, sim, overwrite)

    writer = open_writer() if comm is None else open_output(sim, open_writer, bool(resume))
    if resume and not quiet:
        click.echo(f"resume     from t = {sim.time:.6g} s, step {sim.steps}, frame {sim.frames}", err=True)
    prog = Progress(sim, quiet)
    t0 = time.perf_counter()
    steps0 = sim.steps
    stop = StopRequest()
    try:
        with stop:
            sim.run(writer, progress=prog, max_steps=max_steps, poll=stop.check)
    except UnstableError as e:
        prog.close()
        writer.close("unstable", str(e), sim)
        if root:
            click.echo(f"sphsim: UNSTABLE: {e}\nsphsim: the output {path} keeps every frame written "
                       f"so far and the failing state as its last frame.", err=True)
        sys.exit(e.exit_code)
    except KeyboardInterrupt:
        prog.close()
        writer.close("interrupted", f"interrupted at step {sim.steps}", sim)
        if root:
            click.echo(f"sphsim: interrupted at t = {sim.time:.6g} s (step {sim.steps}); {path} "
                       f"keeps {sim.frames} frames; continue with: sphsim run --resume "
                       f"{shlex.quote(str(path))} (the file holds the scene and its --set options)",
                       err=True)
        sys.exit(130)
    except OutputError as e:
        prog.close()
        # best effort on a full disk: the status says what happened, the sidecar lists the
        # frames written
        writer.close("error", str(e), sim)
        # HDF5 could not close the file (the disk is full): what was flushed stays
        fail(e, hard=writer.close_failed)
    prog.close()
    done = sim.time >= sc["time.duration"] * (1 - 1e-12)
    writer.close("complete" if done else "interrupted",
                 "" if done else f"stopped by --max-steps at step {sim.steps}", sim)
    wall = time.perf_counter() - t0
    if not quiet and sim.steps == steps0 and done:
        click.echo(f"done       nothing to run: {path} already reached t = {sim.time:.4g} s, the "
                   f"scene's time.duration ({sim.frames} frames); to go on, resume with a longer "
                   "one: --set time.duration=...", err=True)
    elif not quiet:
        steps = sim.steps - steps0
        ms = 1000 * sim.wall_steps / max(steps, 1)
        click.echo(f"done       {steps} steps to t = {sim.time:.4g} s in {wall:.1f} s wall "
                   f"({ms:.2f} ms/step, {sim.frames} frames) -> {path}", err=True)
        pt = sim.phase_times()
        tot = sum(pt.values()) or 1.0
        click.echo("phases     " + ", ".join(f"{k} {100 * v / tot:.0f}%" for k, v in pt.items() if v > 0),
                   err=True)


@cli.command()
@click.argument("scene", required=False, type=click.Path())
@click.option("--set", "overrides", multiple=True, metavar="TABLE.KEY=VALUE", help="Override a parameter.")
@friendly
def check(scene, overrides):
    """Validate SCENE and print its start-up summary, without running it."""
    from .scene.loader import load_scene
    from .solver.simulation import Simulation

    from .io.files import scene_output_path

    sc = load_scene(scene, list(overrides))
    out = scene_output_path(sc)  # (the rule `run` applies: a scene writes inside the folder)
    sim = Simulation(sc)
    compiling_note(sim)
    click.echo(summary_text(sim, sim.summary(), out))
    click.echo("ok: the scene is valid")


@cli.command()
@click.argument("path", type=click.Path())
@friendly
def repair(path):
    """Make the file of a killed run (kill -9, a crash, a power cut) readable by every HDF5
    tool: h5py, h5dump, ParaView. Clears the marks its writer left open (as `h5clear -s`
    does) and sets its status to "interrupted"; the frames are not touched. `--resume`
    continues such a file as it is."""
    from .io.resume import repair as repair_run

    click.echo(f"sphsim: {path}: {repair_run(path)}", err=True)


@cli.command()
@click.option("--markdown", is_flag=True, help="Print the reference page (docs/parameters.md).")
def params(markdown):
    """List every scene parameter: name, unit, default, range, meaning."""
    from .scene.params import PARAMS, reference_markdown

    if markdown:
        click.echo(reference_markdown())
        return
    for p in PARAMS:
        click.echo(f"{p.name:28s} {p.unit:9s} default {p.default_text():10s} {p.range_text():24s} {p.meaning}")


def main():
    try:
        cli(standalone_mode=True)
    except KeyboardInterrupt:
        click.echo("sphsim: interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
