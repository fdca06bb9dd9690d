"""Named choices, resolved when the solver's passes compile.

A family of terms (the smoothing kernels, the equations of state, the pressure-force forms,
the viscosities) is a Registry of entries; an entry is a small class whose jitted functions
are the term. A scene chooses an entry by its name (the parameter table lists the names),
and the solver's passes call the term through `registry.function(attr)`, a dispatcher that
takes the choices as its first argument, a literal string fixed when the pass is built
(`"kernel=wendland gradient=wendland eos=tait ..."`, Terms), and compiles into a direct call
of the chosen entry's function: no branch on the choice runs, and the numba disk cache keys
each pass by that string, so it keeps working (a pass that captured a jitted function would
be recompiled in every process).

    @KERNELS.register
    class MyKernel(Kernel):
        name = "mine"
        ...

    w = KERNELS.function("w")      # in a pass: w(TERMS, r2, c)
"""

from __future__ import annotations

import functools

from numba import types
from numba.extending import overload

_NARGS_MAX = 12


class Registry:
    """The entries of one family, by name (in the order they were registered)."""

    def __init__(self, family: str, meaning: str):
        self.family, self.meaning = family, meaning
        self._entries: dict[str, type] = {}
        self._functions: dict[str, object] = {}

    def register(self, entry):
        """Add an entry (a class with a `name`); usable as a class decorator."""
        if entry.name in self._entries:
            raise ValueError(f"{self.family}: {entry.name!r} is registered twice")
        self._entries[entry.name] = entry
        return entry

    def __getitem__(self, name: str):
        try:
            return self._entries[name]
        except KeyError:
            raise KeyError(f"no {self.family} named {name!r}; the {self.family} entries are "
                           f"{', '.join(self._entries)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self._entries

    def __iter__(self):
        return iter(self._entries.values())

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def chosen(self, terms: str, key: str | None = None):
        """The entry a Terms string names for this family (or under `key`)."""
        try:
            return self[Terms.parse(terms)[key or self.family]]
        except KeyError as e:
            raise KeyError(f"{terms!r} names no {key or self.family}: {e}") from None

    def function(self, attr: str, nargs: int, key: str | None = None):
        """A jitted dispatcher f(TERMS, *args) (nargs arguments after TERMS) calling
        self.chosen(TERMS, key).<attr>(*args): TERMS must be a literal string where f is
        called (a constant of the pass, or an argument that is one)."""
        k = (attr, nargs, key)
        if k not in self._functions:
            self._functions[k] = _dispatcher(self, attr, nargs, key)
        return self._functions[k]


class Terms(dict):
    """The choices of a compiled step, family by family, as the literal string the passes
    carry: "kernel=wendland gradient=wendland eos=tait pressure=variational ...". """

    @staticmethod
    @functools.lru_cache(maxsize=None)
    def parse(text: str) -> "Terms":
        t = Terms()
        for word in text.split():
            family, _, name = word.partition("=")
            t[family] = name
        return t

    def text(self) -> str:
        return " ".join(f"{k}={v}" for k, v in self.items())


def _dispatcher(registry: Registry, attr: str, nargs: int, key: str | None):
    if nargs > _NARGS_MAX:
        raise ValueError(f"at most {_NARGS_MAX} arguments")
    names = ", ".join(f"a{k}" for k in range(nargs))
    ns: dict = {}
    # the stub numba overloads (calling it from Python says where it belongs)
    fname = f"{key or registry.family}_{attr}"
    exec(f"def {fname}(terms, {names}):\n"
         f"    raise TypeError('{fname} runs in compiled passes only; call the entry\\'s "
         f"{attr} directly')\n", ns)
    stub = ns[fname]

    def resolve(terms):
        if not isinstance(terms, types.StringLiteral):
            return None  # (numba types the call again with the literal)
        scope = {"fn": getattr(registry.chosen(terms.literal_value, key), attr)}
        exec(f"def impl(terms, {names}):\n    return fn({names})\n", scope)
        return scope["impl"]

    # the typer takes the stub's arguments by name, as numba requires
    scope = {"resolve": resolve}
    exec(f"def typer(terms, {names}):\n    return resolve(terms)\n", scope)
    overload(stub, inline="always")(scope["typer"])
    return stub
