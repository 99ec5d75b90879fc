"""Every public name of every module is documented (numpydoc-style docstrings)."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

PACKAGES = ("codegen", "adaptive", "adaptive.controllers", "adaptive.embedded", "adaptive.nn",
            "adaptive.realtime", "analysis", "scenarios")


def modules() -> list[str]:
    names = []
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        names.append(pkg)
        names += [f"{pkg}.{m.name}" for m in pkgutil.iter_modules(mod.__path__)
                  if not m.ispkg and m.name != "__main__"]
    return sorted(set(names))


@pytest.mark.parametrize("name", modules())
def test_public_names_documented(name: str) -> None:
    module = importlib.import_module(name)
    assert inspect.getdoc(module), f"{name} has no module docstring"
    public = getattr(module, "__all__", None)
    assert public is not None, f"{name} declares no __all__"
    missing = []
    for attr in public:
        obj = getattr(module, attr)
        if (inspect.isfunction(obj) or inspect.isclass(obj)) and not inspect.getdoc(obj):
            missing.append(attr)
        if inspect.isclass(obj):
            missing += [f"{attr}.{m}" for m, f in vars(obj).items()
                        if inspect.isfunction(f) and not m.startswith("_")
                        and not inspect.getdoc(f)]
    assert not missing, f"{name}: undocumented public names {missing}"
