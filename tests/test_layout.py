"""The four import packages must be this repository's, not same-named PyPI distributions."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["codegen", "adaptive", "analysis", "scenarios"])
def test_package_resolves_inside_repository(name: str) -> None:
    module = __import__(name)
    assert Path(module.__file__).resolve().is_relative_to(REPO), module.__file__
