"""`sphsim probes OUT.h5`: the probes, gauges and wall forces a run sampled (/probes), as a
table, a CSV file and a plot, with measured data overlaid (--compare)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import click
import numpy as np

from ..console import HELP, friendly
from ..errors import InputError
from ..io.files import check_folder, write_atomically
from ..io.reader import open_run


def columns(pr: dict, dim: int) -> list[tuple[str, np.ndarray]]:
    """(header, values) of each CSV column: time, step, then each item (a force by
    component, NAME_x ...), its unit in brackets."""
    cols = [("time [s]", pr["time"]), ("step", pr["step"])]
    for name, it in pr["items"].items():
        d = it["data"]
        if d.ndim == 1:
            cols.append((f"{name} [{it['unit']}]", d))
        else:
            cols += [(f"{name}_{'xyz'[a]} [{it['unit']}]", d[:, a]) for a in range(dim)]
    return cols


def write_csv(path: Path, pr: dict, dim: int) -> None:
    cols = columns(pr, dim)

    def fill(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow([c[0] for c in cols])
            for k in range(len(pr["time"])):
                w.writerow([int(v[k]) if head == "step" else repr(float(v[k]))
                            for head, v in cols])

    check_folder(path.parent if str(path.parent) else Path("."))
    write_atomically(path, fill)


def read_compare(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A CSV of measured data: '#' comment lines, a header row, then a column `time` (s) and
    one column per probe named as the probe (its unit), or the long form: columns `name`,
    `time`, `value`. Returns name -> (times, values)."""
    try:
        text = [ln for ln in Path(path).read_text().splitlines() if ln.strip() and
                not ln.lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"--compare {path}: cannot be read ({e})") from None
    rows = list(csv.reader(text))
    if not rows:
        raise InputError(f"--compare {path}: holds no header row; give a CSV with a header "
                         "such as time,NAME or name,time,value")
    head = [h.strip() for h in rows[0]]
    try:
        data = np.array([[float(x) for x in r] for r in rows[1:] if len(r) == len(head)]
                        if "name" not in head else
                        [[float(x) for i, x in enumerate(r) if head[i] != "name"]
                         for r in rows[1:]], float)
    except ValueError as e:
        raise InputError(f"--compare {path}: a value is not a number ({e}); give numbers "
                         "under the header") from None
    if "name" in head:
        if not {"time", "value"} <= set(head):
            raise InputError(f"--compare {path}: the long form needs columns name, time, value")
        names = [r[head.index("name")].strip() for r in rows[1:]]
        rest = [h for h in head if h != "name"]
        t, v = data[:, rest.index("time")], data[:, rest.index("value")]
        return {n: (t[[m == n for m in names]], v[[m == n for m in names]]) for n in
                dict.fromkeys(names)}
    if "time" not in head:
        raise InputError(f"--compare {path}: no 'time' column (header: {', '.join(head)}); "
                         "name the time column 'time' (s)")
    t = data[:, head.index("time")] if data.size else np.zeros(0)
    return {h: (t, data[:, i]) for i, h in enumerate(head) if h != "time"}


def plot(path: Path, pr: dict, dim: int, compare: dict, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    items = list(pr["items"].items())
    fig, axes = plt.subplots(len(items), 1, figsize=(8, 2.4 * len(items) + 0.6), sharex=True,
                             squeeze=False)
    for ax, (name, it) in zip(axes[:, 0], items):
        d = it["data"]
        if d.ndim == 1:
            ax.plot(pr["time"], d, lw=1, label=f"{name} (sphsim)")
        else:
            for a in range(dim):
                if np.any(d[:, a]):
                    ax.plot(pr["time"], d[:, a], lw=1, label=f"{name}_{'xyz'[a]} (sphsim)")
        for key in (name, f"{name}_x", f"{name}_y", f"{name}_z"):
            if key in compare:
                t, v = compare[key]
                ax.plot(t, v, "k.", ms=2.5, label=f"{key} (measured)")
        ax.set_ylabel(f"{it['kind']} [{it['unit']}]")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()

    check_folder(path.parent if str(path.parent) else Path("."))
    write_atomically(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120))
    plt.close(fig)


@click.command("probes", context_settings=HELP)
@click.argument("run_file", metavar="OUT.h5", type=click.Path())
@click.option("--csv", "csv_path", type=click.Path(), help="Write every sample to this CSV file.")
@click.option("--plot", "plot_path", type=click.Path(), help="Plot them to this PNG file.")
@click.option("--compare", "compare_path", type=click.Path(),
              help="Measured data to overlay on the plot: a CSV with a time column (s) and "
                   "columns named as the probes (or name,time,value rows).")
@friendly
def probes_command(run_file, csv_path, plot_path, compare_path):
    """Print the probes, gauges and wall forces a run sampled, and export them."""
    with open_run(run_file) as run:
        pr = run.probes()
        dim = run.dim
        name = run.parameters.get("scene.name") or Path(run_file).name
    if not pr["items"]:
        raise InputError(f"{run_file} holds no probes: its scene has no [[probe]], [[gauge]] "
                         "or [[force]] (docs/probes.md)")
    if compare_path and not plot_path:
        raise InputError("--compare overlays measured data on the plot; give --plot FILE.png too")
    compare = read_compare(Path(compare_path)) if compare_path else {}
    k = len(pr["time"])
    span = f"t = {pr['time'][0]:.4g}..{pr['time'][-1]:.4g} s" if k else "no samples yet"
    click.echo(f"{run_file}: {len(pr['items'])} probes, {k} samples, {span}")
    for nm, it in pr["items"].items():
        d = it["data"]
        where = it.get("sampled_at", it.get("line_at", it.get("lo")))
        if d.ndim > 1:
            d = (d ** 2).sum(1) ** 0.5
        finite = d[np.isfinite(d)] if k else d
        stats = (f"last {d[-1]:.6g}, min {finite.min():.6g}, max {finite.max():.6g}, mean "
                 f"{finite.mean():.6g}" if finite.size else "no finite samples")
        size = " |F|" if it["kind"] == "force" else ""
        click.echo(f"  {nm:16s} {it['kind']:5s} {it['field']:10s} [{it['unit']}]{size} at "
                   f"{where}: {stats}")
    if csv_path:
        write_csv(Path(csv_path), pr, dim)
        click.echo(f"wrote {csv_path}")
    if plot_path:
        missing = [c for c in compare if c not in {c2[0].split(" [")[0] for c2 in
                                                    columns(pr, dim)}]
        if missing:
            click.echo(f"note: --compare columns without a probe of that name: "
                       f"{', '.join(missing)}", err=True)
        plot(Path(plot_path), pr, dim, compare, str(name))
        click.echo(f"wrote {plot_path}")
    if k and not all(math.isfinite(float(it["data"].ravel()[-1])) or it["field"] != "pressure"
                     for it in pr["items"].values()):
        click.echo("note: a pressure probe's last sample is not finite", err=True)
