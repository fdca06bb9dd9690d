"""`sphsim sweep STUDY --report --metric M --axis K`: a metric against an axis, one line per
combination of the other axes (and repeats), as a PNG (matplotlib, off-screen)."""

from __future__ import annotations

import math
from pathlib import Path

from ..errors import InputError

STATUS_MARK = {"complete": "o", "unstable": "x"}


def default_metric(study, rows: list[dict]) -> str:
    """The reference problem's primary error, else the first probe, else wall_s."""
    from ..accuracy.metrics import PRIMARY

    if study.metrics == "tank":
        return PRIMARY["tank2d"][0]
    if study.metrics == "martin_moyce":
        return PRIMARY["martin_moyce_2d"][0]
    probes = [f"probe.{p.name}" for p in study.probes]
    return probes[0] if probes else "wall_s"


def _number(v) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v)


def plot(study, rows: list[dict], metric: str, axis: str, path: Path) -> int:
    """Draw metric (y) against axis (x); returns the points drawn. Unstable runs are
    marked x at their value where they have one (their metrics are not computed: they
    appear in the legend's count)."""
    if axis not in study.axis_keys:
        raise InputError(f"--axis {axis}: not an axis of {study.source}; choose one of "
                         + ", ".join(study.axis_keys or ["(the study has none)"]))
    known = {k for r in rows for k in r}
    if metric not in known:
        cands = sorted(k for k in known if any(_number(r.get(k)) is not None for r in rows))
        raise InputError(f"--metric {metric}: no run has it; choose one of {', '.join(cands)}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    others = [k for k in study.axis_keys if k != axis] + (["repeat"] if study.repeat else [])
    xs_all = [r.get(axis) for r in rows]
    numeric = all(_number(x) is not None for x in xs_all)
    cats = sorted({str(x) for x in xs_all}) if not numeric else []
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(str(r.get(k)) for k in others), []).append(r)
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    drawn = 0
    for g, members in sorted(groups.items()):
        pts = []
        for r in members:
            y = _number(r.get(metric))
            x = _number(r.get(axis)) if numeric else cats.index(str(r.get(axis)))
            if y is not None and math.isfinite(y):
                pts.append((x, y, r.get("status")))
        if not pts:
            continue
        pts.sort()
        label = ", ".join(f"{k}={v}" for k, v in zip(others, g)) or None
        line, = ax.plot([p[0] for p in pts], [p[1] for p in pts], "-", label=label)
        for x, y, st in pts:
            ax.plot([x], [y], STATUS_MARK.get(st, "s"), color=line.get_color())
        drawn += len(pts)
    if drawn == 0:
        plt.close(fig)
        raise InputError(f"--metric {metric}: no run has a finite value of it to plot")
    xv = [_number(x) for x in xs_all] if numeric else []
    if numeric and min(xv) > 0 and max(xv) / min(xv) >= 10:
        ax.set_xscale("log")
    if not numeric:
        ax.set_xticks(range(len(cats)), cats)
    ax.set_xlabel(axis)
    ax.set_ylabel(metric)
    n_unst = sum(1 for r in rows if r.get("status") == "unstable")
    ax.set_title(f"{study.name}: {metric} against {axis} ({len(rows)} runs"
                 f"{f', {n_unst} unstable' if n_unst else ''})", fontsize=10)
    ax.grid(True, alpha=0.3)
    if len(groups) > 1:
        ax.legend(fontsize=7)
    fig.tight_layout()
    from ..io.files import write_atomically

    write_atomically(Path(path), lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)
    return drawn
