"""A package's public names loaded on first use (PEP 562): the ``__getattr__`` and ``__dir__``
of ``mgddf_pin`` and ``mgddf_pin.step.tasks``, so that importing them loads no module a caller
does not use (a command that refuses its input does so before numba and the compiled step).
Import-time machinery, like the kernel cache's check beside it (:mod:`.jit_cache`)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from importlib import import_module


def lazy_names(package: str, where: dict[str, str], modules: frozenset[str] = frozenset()
               ) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package``: ``where`` maps each public name to the
    module (relative to ``package``) that holds it; a name in ``modules`` is that module
    itself. A name is looked up once, then kept in the package's namespace."""

    def __getattr__(name: str) -> object:
        source = where.get(name)
        if source is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module = import_module(source, package)
        value = module if name in modules else getattr(module, name)
        setattr(sys.modules[package], name, value)  # (the next use is a plain global)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__
