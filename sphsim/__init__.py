"""sphsim: a fast, honest SPH fluid simulator for the command line.

The Python API, in the order the data flows:

    import sphsim
    scene = sphsim.load_scene("configs/dambreak.toml", ["time.duration=0.5"])
    sim = sphsim.Simulation(scene)     # particles and the compiled step
    sim.advance()                      # one step, or:
    sphsim.run(scene, "out.h5", overwrite=True)   # the whole run, written to HDF5
    with sphsim.open_run("out.h5") as run:        # read it back
        x = run.frame(run.n_frames - 1)["position"]
"""

from .version import __version__

_API = {
    "load_scene": "sphsim.scene.loader", "parse_scene": "sphsim.scene.loader", "Scene": "sphsim.scene.loader",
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


def run(scene, out=None, overwrite: bool = False, progress=None):
    """Run a scene (a Scene or a path) to its duration, writing HDF5; returns the Simulation.
    Raises UnstableError (the file keeps every frame and the failing state)."""
    from .errors import UnstableError
    from .io.writer import Writer
    from .scene.loader import Scene, load_scene
    from .solver.simulation import Simulation

    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    sim = Simulation(sc)
    writer = Writer.create(out or sc["output.path"], sim, overwrite)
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
