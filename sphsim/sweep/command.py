"""`sphsim sweep STUDY.toml`: the command line of a parameter study (docs/sweep.md).

Exit status: 0 every run complete or recorded unstable; 1 some run failed (the table's
message says why); 2 bad input (the study, a flag; nothing runs); 130 interrupted (the
same command continues).
"""

from __future__ import annotations

import sys
import time

import click

from ..console import HELP, friendly, human_bytes


def _summary(study, states) -> list[str]:
    n = len(study.runs)
    parts = [r.particles for r in study.runs]
    lines = [f"study      {study.source}: {n} run{'s' if n != 1 else ''} ({study.describe_axes()})"
             f" -> {study.folder}",
             f"scene      {study.scene_source}" + (f" with --set {' --set '.join(study.fixed)}"
                                                   if study.fixed else ""),
             f"particles  {min(parts):,}..{max(parts):,} per run, {sum(parts):,} in all",
             f"output     about {human_bytes(sum(r.output_bytes for r in study.runs))} before "
             f"compression, {n} file{'s' if n != 1 else ''}"]
    count = {s: states.count(s) for s in set(states)}
    done = count.get("complete", 0) + count.get("unstable", 0)
    if done or count.get("partial"):
        lines.append(f"folder     {count.get('complete', 0)} finished (skipped), "
                     f"{count.get('unstable', 0)} unstable (recorded, not retried), "
                     f"{count.get('partial', 0)} to resume, {count.get('new', 0)} to start")
    if study.metrics != "none" or study.probes:
        what = [f"{study.metrics} accuracy metrics"] if study.metrics != "none" else []
        what += [f"{len(study.probes)} probe{'s' if len(study.probes) > 1 else ''}"] if study.probes else []
        lines.append(f"metrics    {', '.join(what)}")
    return lines


def _dry_run(study, states) -> None:
    click.echo(f"{'run':>4}  {'state':<9} {'particles':>10}  {'file':<48} changes")
    for r, s in zip(study.runs, states):
        ch = ", ".join(f"{k}={v}" for k, v in r.values.items())
        if r.repeat is not None:
            ch += (", " if ch else "") + f"repeat {r.repeat}"
        click.echo(f"{r.index:>4}  {s:<9} {r.particles:>10,}  {r.file:<48} {ch or '-'}")


@click.command("sweep", context_settings=HELP)
@click.argument("study_path", metavar="STUDY.toml", type=click.Path(dir_okay=False))
@click.option("--dry-run", is_flag=True, help="List the runs (and what the folder holds); run nothing.")
@click.option("--report", is_flag=True,
              help="Rebuild the table from the run files and plot --metric against --axis.")
@click.option("--metric", help="With --report: the table column to plot (default: the reference "
                               "problem's error, else the first probe, else wall_s).")
@click.option("--axis", help="With --report: the axis key on x (default: the first axis).")
@click.option("--plot", "plot_path", metavar="FILE.png",
              help="With --report: the picture (default: METRIC_vs_AXIS.png in the study folder).")
@click.option("--scheduler", metavar="tcp://HOST:8786", help="Run on this Dask scheduler.")
@click.option("--scheduler-file", type=click.Path(dir_okay=False),
              help="Run on the Dask scheduler that wrote this file.")
@click.option("--workers", type=int, help="Local worker processes (default: the cores / --threads, "
                                          "at most the runs).")
@click.option("--threads", type=int, help="Numba threads per run (default: the study's, else 1; "
                                          "more when there are fewer runs than cores).")
@click.option("--out", "folder", type=click.Path(file_okay=False),
              help="The study folder (default: [study] folder, else the file's name beside it).")
@click.option("--quiet", "-q", is_flag=True, help="No summary or progress bar (errors still print).")
@friendly
def sweep_command(study_path, dry_run, report, metric, axis, plot_path, scheduler, scheduler_file,
                  workers, threads, folder, quiet):
    """Run a parameter study: every combination of a sweep file's axes, one Dask task per
    run, one HDF5 file per run in the study folder, and a table (study.csv, study.json).

    Finished runs are skipped and interrupted ones resumed, so after Ctrl-C the same command
    continues. Exit status: 0 done (every run complete or recorded unstable), 1 some run
    failed (see the table), 2 bad input (nothing runs), 130 interrupted.

    \b
    sphsim sweep study.toml --dry-run
    sphsim sweep study.toml                         # a local cluster sized to the machine
    sphsim sweep study.toml --scheduler tcp://head:8786
    sphsim sweep study.toml --report --metric p_rms --axis fluid.spacing
    """
    from ..errors import InputError
    from . import engine
    from .driver import run_study, state_of
    from .study import load_study, repeat_warning

    say = (lambda s: None) if quiet else (lambda s: click.echo(s, err=True))
    if scheduler and scheduler_file:
        raise InputError("give --scheduler or --scheduler-file, not both")
    if (scheduler or scheduler_file) and workers is not None:
        raise InputError("--workers sizes a local cluster; an existing scheduler has its own "
                         "workers (leave --workers out)")
    if not report and (metric or axis or plot_path):
        raise InputError("--metric, --axis and --plot go with --report")
    if threads is not None and threads < 1:
        raise InputError(f"--threads {threads}: give 1 or more")
    from pathlib import Path

    # (--out is relative to the working folder; [study] folder to the sweep file's)
    study = load_study(study_path, Path(folder).resolve() if folder else None)
    states = [state_of(study.folder / r.file) for r in study.runs]
    if report:
        _report(study, metric, axis, plot_path, say)
        return
    if not quiet or dry_run:
        for line in _summary(study, states):
            click.echo(line, err=not dry_run)
        warn = repeat_warning(study)
        if warn:
            click.echo(f"warning    {warn}", err=not dry_run)
    if dry_run:
        _dry_run(study, states)
        return
    cluster = None
    if scheduler or scheduler_file:
        cluster = engine.connect(scheduler, scheduler_file, threads or study.threads or 1)
    t0 = time.perf_counter()
    try:
        with _StopSignals():
            rows = run_study(study, cluster, workers=workers, threads=threads,
                             progress=not quiet, log=say)
    except KeyboardInterrupt:
        done = sum(1 for r in study.runs
                   if state_of(study.folder / r.file) in ("complete", "unstable"))
        click.echo(f"sphsim: interrupted: {done} of {len(study.runs)} runs finished; the others "
                   f"resume where they stopped with the same command: sphsim sweep {study_path}",
                   err=True)
        sys.exit(130)
    finally:
        if cluster is not None:
            cluster.close()
    count = {}
    for r in rows:
        count[r.get("status")] = count.get(r.get("status"), 0) + 1
    ran = sum(1 for r in rows if r.get("action") in ("ran", "resumed"))
    say(f"done       {ran} run{'s' if ran != 1 else ''} in {engine.seconds(time.perf_counter() - t0)}"
        f" ({sum(1 for r in rows if r.get('action') == 'skipped')} skipped): "
        f"{count.get('complete', 0)} complete, {count.get('unstable', 0)} unstable, "
        f"{len(rows) - count.get('complete', 0) - count.get('unstable', 0)} failed -> "
        f"{study.folder / 'study.csv'}, study.json")
    failed = [r for r in rows if r.get("status") not in ("complete", "unstable")]
    if failed:
        r = failed[0]
        click.echo(f"sphsim: {len(failed)} run{'s' if len(failed) > 1 else ''} failed; run "
                   f"{r['run']} ({r.get('file')}): {r.get('status')}: {r.get('message', '')}",
                   err=True)
        sys.exit(1)


class _StopSignals:
    """SIGINT and SIGTERM stop the study (engine.execute: the runs close their files at a
    step's end); a second one leaves at once."""

    def __enter__(self):
        import signal

        from .engine import STOP

        STOP.clear()
        self.old = {}

        def handler(sig, frame):
            STOP.set()
            raise KeyboardInterrupt

        for sig in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(sig) is not signal.SIG_IGN:  # (a background job ignores SIGINT)
                self.old[sig] = signal.signal(sig, handler)
        return self

    def __exit__(self, *exc):
        import signal

        for sig, old in self.old.items():
            signal.signal(sig, old)
        return False


def _report(study, metric, axis, plot_path, say) -> None:
    from pathlib import Path

    from ..errors import InputError
    from . import report, table
    from .driver import rebuild_rows

    if not study.folder.is_dir():
        raise InputError(f"{study.folder}: the study folder does not exist yet; run the study "
                         f"first (sphsim sweep {study.source})")
    rows = rebuild_rows(study)
    csv_path, json_path = table.write(study, rows)
    done = sum(1 for r in rows if r.get("status") == "complete")
    say(f"table      {len(rows)} runs ({done} complete) -> {csv_path}, {json_path.name}")
    if not study.axis_keys:
        say("plot       none: the study has no axis")
        return
    metric = metric or report.default_metric(study, rows)
    axis = axis or study.axis_keys[0]
    path = Path(plot_path) if plot_path else study.folder / f"{metric}_vs_{axis}.png"
    if not path.parent.is_dir():
        raise InputError(f"--plot {path}: the folder {path.parent} does not exist")
    n = report.plot(study, rows, metric, axis, path)
    say(f"plot       {metric} against {axis}, {n} points -> {path}")
