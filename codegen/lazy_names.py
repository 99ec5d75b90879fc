"""A package's public names imported on first use (PEP 562 module ``__getattr__``).

A package that re-exports its submodules' names imports them all when any one is used; the
``gimbal`` command would pay seconds of imports (sympy, python-control, scipy.signal, Dask) for
``--help``. :func:`lazy_names` gives a package ``__getattr__`` and ``__dir__`` functions that
import the submodule holding a name when the name is first read.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterable, Mapping
from typing import Any

__all__ = ["lazy_names"]


def lazy_names(package: str, names: Mapping[str, Iterable[str]]
               ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` of ``package`` for names held by its submodules.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    names : mapping of str to iterable of str
        Submodule (relative to ``package``, without the dot) -> the public names it holds.

    Returns
    -------
    getattr, dir : callable
        To assign to the package's ``__getattr__`` and ``__dir__``. A name read once is stored
        in the package, so later reads do not call ``getattr`` again.

    Examples
    --------
    >>> __getattr__, __dir__ = lazy_names(__name__, {"loop": ("ClosedLoop", "LoopConfig")})
    """
    where = {name: module for module, group in names.items() for name in group}

    def __getattr__(name: str) -> Any:
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{module}", package), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__
