"""Whether two git revisions compute the same particles, bit for bit, on every shipped scene.

    python benchmarks/compare_results.py REV [REV2] [--steps 300] [--threads 1] [--scenes a,b]

Each revision is checked out into a temporary git worktree (REV2 omitted: the working tree
as it is) and each shipped scene (configs/*.toml and the built-in dam break) runs there in a
fresh process with `sphsim run SCENE --max-steps STEPS`, writing a frame every few steps
(`output.interval` set to about 20 steps, the same in both), to an HDF5 file of float64
fields; then every frame's particle datasets of the two files are compared exactly. A
restructuring of the code must leave them identical (issue 18); a change of the physics
shows where and by how much the results move. Prints one line a scene; exit status 1 when
any differs.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENES = sorted(p.stem for p in (ROOT / "configs").glob("*.toml")) + ["builtin"]


def run_scene(tree: Path, scene: str, out: Path, steps: int, threads: int, cache: Path) -> str:
    """Run one scene in `tree` (a checkout) to `out`; returns stderr on failure, else ''."""
    args = [] if scene == "builtin" else [str(tree / "configs" / f"{scene}.toml")]
    # frames every ~20 steps of the scene's own dt: several frames in STEPS steps
    probe = subprocess.run(
        [sys.executable, "-c",
         "import sys, sphsim; sc = sphsim.load_scene(sys.argv[1] if len(sys.argv) > 1 else None);"
         "s = sphsim.Simulation(sc).summary(); print(s['dt'])", *args],
        env=dict(os.environ, PYTHONPATH=str(tree), SPHSIM_CACHE_DIR=str(cache)),
        capture_output=True, text=True, cwd=str(tree.parent))
    if probe.returncode:
        return probe.stderr[-2000:]
    interval = 20 * float(probe.stdout.strip().splitlines()[-1])
    cmd = [sys.executable, "-m", "sphsim", "run", *args, "--out", str(out), "--max-steps",
           str(steps), "--threads", str(threads), "--quiet", "--set",
           f"output.interval={interval!r}", "--set", "output.precision='float64'"]
    res = subprocess.run(cmd, env=dict(os.environ, PYTHONPATH=str(tree),
                                       SPHSIM_CACHE_DIR=str(cache)),
                         capture_output=True, text=True, cwd=str(tree.parent))
    return "" if res.returncode == 0 else res.stderr[-2000:]


def compare(a: Path, b: Path) -> str:
    """'' when every particle dataset and frame table entry of the two files is identical;
    else what differs first."""
    with h5py.File(a, "r", swmr=True) as fa, h5py.File(b, "r", swmr=True) as fb:
        for name in ("time", "step", "offset", "count"):
            x, y = fa[f"frames/{name}"][...], fb[f"frames/{name}"][...]
            if x.shape != y.shape or not np.array_equal(x, y):
                return f"frames/{name} differs ({x.shape[0]} and {y.shape[0]} frames)"
        names = sorted(set(fa["particles"]) | set(fb["particles"]))
        for name in names:
            if name not in fa["particles"] or name not in fb["particles"]:
                return f"particles/{name} is in one file only"
            x, y = fa[f"particles/{name}"][...], fb[f"particles/{name}"][...]
            if x.shape != y.shape:
                return f"particles/{name}: shapes {x.shape} and {y.shape}"
            if not np.array_equal(x, y):
                bad = np.flatnonzero(np.any((x != y).reshape(x.shape[0], -1), axis=1))
                offs = fa["frames/offset"][...]
                frame = int(np.searchsorted(offs, bad[0], side="right") - 1)
                rel = float(np.max(np.abs(x - y)) / max(np.max(np.abs(x)), 1e-300))
                return (f"particles/{name}: {bad.size} rows differ, the first in frame {frame}; "
                        f"largest difference {rel:.2e} of the largest value")
        return f"identical ({fa['frames/time'].shape[0]} frames)"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("revs", nargs="+", help="REV [REV2]; REV2 omitted: the working tree")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--scenes", default=",".join(SCENES))
    a = ap.parse_args()
    if len(a.revs) > 2:
        ap.error("give one or two revisions")
    tmp = Path(tempfile.mkdtemp(prefix="sphsim-results-"))
    trees, added = [], []
    for rev in a.revs:
        wt = tmp / rev.replace("/", "_")
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), rev],
                       check=True, capture_output=True)
        trees.append(wt)
        added.append(wt)
    if len(trees) == 1:
        trees.append(ROOT)
    labels = [a.revs[0], a.revs[1] if len(a.revs) == 2 else "working tree"]
    failed = 0
    try:
        for scene in a.scenes.split(","):
            outs = []
            for k, tree in enumerate(trees):
                out = tmp / f"{scene}.{k}.h5"
                err = run_scene(tree, scene, out, a.steps, a.threads, tmp / f"cache{k}")
                if err:
                    print(f"{scene:18s} {labels[k]}: the run failed: {err.strip().splitlines()[-1]}")
                    failed += 1
                    break
                outs.append(out)
            else:
                verdict = compare(*outs)
                failed += not verdict.startswith("identical")
                print(f"{scene:18s} {verdict}")
        print(f"{a.steps} steps, {a.threads} thread(s): {labels[0]} against {labels[1]}")
    finally:
        for wt in added:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)],
                           capture_output=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
