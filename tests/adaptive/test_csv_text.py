"""CSV text: the compiled formatter writes exactly what Python's ``%.10g`` writes."""

from __future__ import annotations

import numpy as np
import pytest

import adaptive.csv_text as csv_text
from adaptive.csv_text import compiled_formatter, format_rows


def _hard_values(rng: np.random.Generator) -> np.ndarray:
    """Every decade of the double range, subnormals, signed zeros, non-finite values, the
    switch to an exponent (1e-5 / 1e-4, 1e10) and rounding ties at the 10th digit."""
    spread = rng.standard_normal(60_000) * 10.0 ** rng.integers(-320, 308, 60_000)
    edges = [0.0, -0.0, np.nan, -np.nan, np.inf, -np.inf, 5e-324, -2.2e-308,
             1.7976931348623157e308, 1e-5, 9.99999999995e-5, 1e-4, 1e10, 9999999999.5,
             9999999999.4, 0.00012345678905, 123456789.05, 0.5, 2.5, 0.1, 1 / 3, -7.0]
    return np.concatenate([spread, rng.standard_normal(20_000), edges])


def test_compiled_text_equals_python_percent_format(rng) -> None:
    if compiled_formatter() is None:
        pytest.skip("no C++ compiler: format_rows uses the Python format itself")
    x = _hard_values(rng)
    block = np.resize(x, (x.size // 6 + 1, 6))
    got = format_rows(block)
    want = "".join(",".join(f"{v:.10g}" for v in row) + "\n" for row in block.tolist())
    assert got.decode() == want
    assert format_rows(block, compiled=False) == got
    # Rows of an (n, 1) block, a non-contiguous view, and nothing at all.
    col = block[::3, 2:3]
    assert format_rows(col).decode() == "".join(f"{v:.10g}\n" for v in col[:, 0])
    assert format_rows(np.zeros((0, 4))) == b""


def test_without_a_compiler_the_build_says_so(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(csv_text.shutil, "which", lambda name: None)
    meta = csv_text._build(tmp_path)
    assert meta == {"compiled": False, "compiler_error": "no C++ compiler found"}
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match=r"need a 2-d block, got shape \(3,\)"):
        format_rows(np.zeros(3))
