"""A helper process of a cold start (precompile.prepare): it compiles the parts of a step
named on its stdin into numba's disk cache, on a stepper with no particles, and exits.

    python -m sphsim.solver.compile_helper  < job (a pickle: choices, constants, parts)

It sits above the stepper and precompile, which it uses: precompile only starts it by
module name, so neither imports the other's user.
"""

from __future__ import annotations

import pickle
import sys

from .layout import Choices
from .precompile import package_folder
from .stepper import Stepper


def main() -> None:
    job = pickle.loads(sys.stdin.buffer.read())
    here = str(package_folder())
    if here != job["package"]:
        sys.exit(f"sphsim.solver.compile_helper: this helper imported the sphsim in {here}, not "
                 f"the one in {job['package']}; nothing compiled")
    st = Stepper.empty(Choices(*job["ch"]), job["prm"], job["obst"], job["phased"],
                       job.get("scheme", "wcsph"))
    units = st.compile_units()
    for name in job["units"]:
        units[name]()


if __name__ == "__main__":
    main()
