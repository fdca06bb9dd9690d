"""The study table: one row per run, written as study.csv and study.json in the study's
folder (each replaced atomically, after every run that ends, so a stopped study keeps the
table of what it finished).

Columns, in order: run (its index), the axis keys (their values), repeat (with [repeat]),
status (complete, unstable, interrupted, pending, failed, error), action (this
invocation: ran, resumed, skipped), steps, frames, t_end [s], wall_s (the run's own wall
time at its last frame [s], over all its pieces when resumed), task_s (this invocation's
task [s], setup and file included), particles (in the last frame), resumed_from_step (-1:
not resumed), threads (Numba), worker, file, hash, message, then the metrics (accuracy.metrics
keys) and probe.NAME values (units: docs/sweep.md). JSON: {"study", "source", "scene",
"folder", "axes", "columns", "rows"} with NaN written as null.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from ..io.files import write_atomically

FIRST = ["run"]
LATER = ["status", "action", "steps", "frames", "t_end", "wall_s", "task_s", "particles",
         "resumed_from_step", "threads", "worker", "file", "hash", "message"]
HIDDEN = {"start", "end"}  # the benchmark's timestamps: in the rows, not the table


def columns(study, rows: list[dict]) -> list[str]:
    cols = FIRST + study.axis_keys + (["repeat"] if study.repeat else []) + LATER
    seen = set(cols) | HIDDEN
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                cols.append(k)
    return cols


def _cell(v):
    from .study import _literal

    if v is None:
        return ""
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (list, tuple)):
        return _literal(v)
    return v


def _json(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write(study, rows: list[dict]) -> tuple[Path, Path]:
    """study.csv and study.json in the study's folder; returns their paths."""
    cols = columns(study, rows)
    csv_path, json_path = study.folder / "study.csv", study.folder / "study.json"

    def put_csv(tmp):
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for r in rows:
                w.writerow([_cell(r.get(c)) for c in cols])

    def put_json(tmp):
        doc = dict(study=study.name, source=study.source, scene=study.scene_source,
                   folder=str(study.folder), set=study.fixed,
                   axes=[dict(keys=keys, points=len(vals)) for keys, vals in study.axes],
                   repeat=study.repeat, columns=cols,
                   rows=[{c: _json(r.get(c)) for c in cols if c in r} for r in rows])
        Path(tmp).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")

    write_atomically(csv_path, put_csv)
    write_atomically(json_path, put_json)
    return csv_path, json_path
