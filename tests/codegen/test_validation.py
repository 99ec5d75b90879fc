"""The shared table checks: each kind of mistake has one message, and the loaders use them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from codegen import validation as check
from codegen.validation import ParameterError

W = "t.toml: sec.f"


@pytest.mark.parametrize(("call", "message"), [
    (lambda: check.require_keys(3, {"a"}, "t.toml", section="sec"),
     "t.toml: sec must be a table with keys ['a'], got 3"),
    (lambda: check.require_keys({"a": 1}, {"a", "b"}, "t.toml", section="sec"),
     "t.toml: missing field(s) ['sec.b']"),
    (lambda: check.require_keys({"a": 1, "c": 2}, {"a"}, "t.toml"),
     "t.toml: unknown field(s) ['c']; allowed: ['a']"),
    (lambda: check.number("1", W), "t.toml: sec.f = '1' must be a number"),
    (lambda: check.number(True, W), "t.toml: sec.f = True must be a number"),
    (lambda: check.number(math.nan, W), "t.toml: sec.f = nan must be finite"),
    (lambda: check.number(0.0, W, 0.0, 1.0, lo_open=True, unit="kg"),
     "t.toml: sec.f = 0.0 out of range (0, 1] kg"),
    (lambda: check.number(5.0, W, None, 2.0, hint="mm written as m?"),
     "t.toml: sec.f = 5.0 out of range (-inf, 2]; mm written as m?"),
    (lambda: check.integer(1.0, W), "t.toml: sec.f = 1.0 must be a whole number"),
    (lambda: check.integer(7, W, 0, 5), "t.toml: sec.f = 7 out of range [0, 5]"),
    (lambda: check.boolean("yes", W), "t.toml: sec.f = 'yes' must be true or false"),
    (lambda: check.string(3, W), "t.toml: sec.f = 3 must be a string"),
    (lambda: check.numbers([1.0], W, 2, ("azimuth", "elevation")),
     "t.toml: sec.f must be a list of 2 numbers [azimuth, elevation], got [1.0]"),
    (lambda: check.numbers([1.0, -1.0], W, 2, lo=0.0),
     "t.toml: sec.f[1] = -1.0 out of range [0, inf)"),
    (lambda: check.choice("x", W, ("b", "a")), "t.toml: sec.f = 'x'; allowed: ['a', 'b']"),
])
def test_each_mistake_has_one_message(call, message):
    with pytest.raises(ParameterError) as err:
        call()
    assert str(err.value) == message


def test_valid_values_pass_through():
    assert check.number(np.float64(0.5), W, 0.0, 1.0) == 0.5
    assert check.integer(np.int64(3), W, 0, 5) == 3
    np.testing.assert_array_equal(check.numbers((1, 2), W, 2), [1.0, 2.0])
    check.require_keys({"a": 1}, {"a", "b"}, W, partial=True)
    check.require_keys({"a": 1}, {"a"}, W, optional={"b"})



# -- one geometry vector in metres among the others in mm ------------------------------------
def _geometry(**vectors: list[float]) -> dict:
    return {"geometry": vectors}


@pytest.mark.parametrize(("field", "vector", "times"), [
    ("r_Gm", [0.0, -0.0445, 0.0], "1.29e+03"),           # 44.5 mm written as 0.0445
    ("r_ab", [0.031625, 0.0, -0.0575], "1e+03"),         # the longest one, in metres
    ("r_Ga", [0.0, 0.0, 0.02], "2.88e+03"),
])
def test_one_vector_in_metres_is_caught(field, vector, times) -> None:
    from codegen import UnusualScaleWarning, load_params

    largest = "r_ma" if field == "r_ab" else "r_ab"
    with pytest.raises(ParameterError) as err:
        load_params("paper", overrides=_geometry(**{field: vector}))
    assert str(err.value) == (              # the numbers as written, in the table's mm
        f"paper.toml + <overrides dict>: geometry.{field} = {vector} mm is {times} times shorter than "
        f"geometry.{largest} (57.5 mm) and below 1 mm: written in metres? (geometry is in mm) "
        "(set allow_unusual_scale = true to run it anyway)")
    with pytest.warns(UnusualScaleWarning, match=rf"geometry\.{field} = "):
        p = load_params("paper", overrides={**_geometry(**{field: vector}),
                                            "allow_unusual_scale": True})
    np.testing.assert_allclose(getattr(p, field), np.array(vector) * 1e-3, rtol=1e-15)


@pytest.mark.parametrize("vector", [[0.0, -0.2, 0.0], [0.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
def test_small_but_plausible_offsets_pass(vector) -> None:
    # a balanced CoG 0.2 mm off the axis (1/290 of the largest offset), on the axis, or 1 mm
    from codegen import load_params

    p = load_params("paper", overrides=_geometry(r_Gm=vector))
    np.testing.assert_allclose(p.r_Gm, np.array(vector) * 1e-3, rtol=1e-15)
