"""sphsim: a fast, honest SPH fluid simulator for the command line.

The Python API, in the order the data flows (SI units throughout: m, s, kg):

    import sphsim
    scene = sphsim.load_scene("configs/dambreak.toml", ["time.duration=0.5"])  # a file
    scene = sphsim.load_scene("martin_moyce_2d")       # a shipped scene, by name
    scene = sphsim.scene_from_dict({"scene": {"dim": 2}, "domain": {"hi": [1.0, 0.6]},
                                    "fluid": {"spacing": 0.02}, "time": {"duration": 0.5},
                                    "block": [{"lo": [0.0, 0.0], "hi": [0.3, 0.3]}]})
    sim = sphsim.Simulation(scene)     # particles and the compiled step
    sim.advance()                      # one step (s), or:
    sphsim.run(scene, "out.h5", overwrite=True)   # the whole run, written to HDF5
    with sphsim.open_run("out.h5") as run:        # read it back
        last = run.frame(run.n_frames - 1)        # {"position": (n, dim) m, "velocity": ...}
        first = run.frame(0, order="id")          # rows sorted by particle id
        path = run.trajectory(42)                 # particle 42's position at every frame

Errors meant for the user are SphsimError subclasses with one-line messages: SceneError
(a bad scene; an InputError), UnstableError (the stability watch stopped the run),
OutputError (writing failed). docs/output-format.md describes the file.
"""

from .version import __version__

__all__ = ["__version__", "load_scene", "parse_scene", "scene_from_dict", "Scene", "Simulation",
           "run", "open_run", "Run", "Writer", "SphsimError", "InputError", "SceneError",
           "UnstableError", "OutputError"]

_API = {
    "load_scene": "sphsim.scene.loader", "parse_scene": "sphsim.scene.loader", "Scene": "sphsim.scene.loader",
    "scene_from_dict": "sphsim.scene.loader", "Run": "sphsim.io.reader",
    "Simulation": "sphsim.solver.simulation", "Writer": "sphsim.io.writer", "open_run": "sphsim.io.reader",
    "SphsimError": "sphsim.errors", "InputError": "sphsim.errors", "SceneError": "sphsim.errors",
    "UnstableError": "sphsim.errors", "OutputError": "sphsim.errors",
    "sweep": "sphsim.sweep",  # sphsim.sweep(study, client=None): a parameter study's table
}


def __getattr__(name):  # imports on first use keep `import sphsim` and `sphsim --help` fast
    if name in _API:
        import importlib

        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'sphsim' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))


def run(scene, out=None, overwrite: bool = False, progress=None):
    """Run a scene (a Scene, a scene file, or a shipped scene's name) to its duration,
    writing HDF5 to out (default: the scene's output.path, which must stay inside the
    working folder); an existing file is replaced only with overwrite. progress(sim) is
    called after every step. Returns the Simulation. Raises UnstableError (the file keeps
    every frame and the failing state), InputError, OutputError."""
    from .errors import UnstableError
    from .io.writer import Writer
    from .scene.loader import Scene, load_scene
    from .solver.simulation import Simulation

    from .io.files import scene_output_path

    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    sim = Simulation(sc)
    writer = Writer.create(out or scene_output_path(sc), sim, overwrite)
    try:
        sim.run(writer, progress=progress)
    except UnstableError as e:
        writer.close("unstable", str(e), sim)
        raise
    except BaseException:
        writer.close("interrupted", "interrupted", sim)
        raise
    writer.close("complete", "", sim)
    return sim
