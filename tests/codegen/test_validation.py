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

