"""Parameter tables: units on load, overrides, and one test per class of bad table."""

from __future__ import annotations

import re
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from codegen import NonphysicalInertiaWarning, ParameterError, UnusualScaleWarning, load_params
from codegen.params import TABLE_DIR


def paper_raw() -> dict:
    with (TABLE_DIR / "paper.toml").open("rb") as fh:
        return tomllib.load(fh)


def dump(raw: dict, path: Path) -> Path:
    """Minimal TOML writer for the table layout (tables of scalars, lists and inline dicts)."""
    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v + '"'
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(float(v)).replace("nan", "nan").replace("inf", "inf")

    lines = [f"{k} = {value(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    for k, v in raw.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {value(vv)}" for kk, vv in v.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_paper_table_in_si(paper) -> None:
    # Table I in mm -> m, Table II masses and inertias as printed, FOR limits in rad.
    np.testing.assert_allclose(paper.r_ab, [0.031625, 0.0, -0.0575], rtol=0, atol=1e-15)
    np.testing.assert_allclose(paper.r_ma, [0.0, 0.0445, 0.0575], rtol=0, atol=1e-15)
    np.testing.assert_allclose(paper.r_Ga, [0.0, 0.0, 0.0575], rtol=0, atol=1e-15)
    np.testing.assert_allclose(paper.r_Gm, [0.0, -0.0445, 0.0], rtol=0, atol=1e-15)
    assert (paper.m_a, paper.m_m) == (0.55, 1.138)
    np.testing.assert_allclose(np.diag(paper.J_a), [0.002, 0.004, 0.002])
    np.testing.assert_allclose(np.diag(paper.J_m), [0.004, 0.003, 0.004])
    off = np.abs(np.concatenate([paper.J_a[np.triu_indices(3, 1)],
                                 paper.J_m[np.triu_indices(3, 1)]]))
    assert np.all((off >= 1e-6) & (off <= 1e-4)), "products of inertia in the 1e-6..1e-5 order"
    np.testing.assert_allclose(np.rad2deg(paper.for_limits), [45.0, 20.0])
    assert paper.to_vector().shape == (27,)


def test_overrides_from_table_and_dict(paper) -> None:
    with pytest.warns(NonphysicalInertiaWarning, match=r"azimuth\.inertia"):
        ex2 = load_params("paper", overrides="example2_distorted")
    np.testing.assert_allclose(ex2.r_Ga, [0.0, -0.01, 0.0575])
    np.testing.assert_allclose(ex2.r_Gm, [0.0, -0.0445, -0.01])
    assert ex2.J_a[0, 1] == ex2.J_a[1, 0] == 0.02
    np.testing.assert_array_equal(ex2.J_m, paper.J_m)
    heavier = load_params("paper", overrides={"elevation": {"mass": 2.0}})
    assert heavier.m_m == 2.0 and heavier.m_a == paper.m_a
    # Several layers apply in order; the source names each. (Same tensor: no second warning.)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        both = load_params("paper", overrides=["example2_distorted", {"elevation": {"mass": 2.0}}])
    assert both.m_m == 2.0 and both.J_a[0, 1] == 0.02
    assert both.source == "paper.toml + example2_distorted.toml + <overrides dict>"


def test_replace_returns_validated_copy(paper) -> None:
    other = paper.replace(r_Ga=[0.0, -0.01, 0.0575])
    np.testing.assert_allclose(other.r_Ga, [0.0, -0.01, 0.0575])
    np.testing.assert_allclose(paper.r_Ga, [0.0, 0.0, 0.0575])
    with pytest.raises(ParameterError, match=r"elevation\.mass = -1\.0 out of range \(0, inf\) kg"):
        paper.replace(m_m=-1.0)
    with pytest.raises(ParameterError, match="unknown parameter"):
        paper.replace(mass=1.0)
    ideal = paper.ideal()
    np.testing.assert_array_equal(ideal.J_a, np.diag(np.diag(paper.J_a)))


def test_nonphysical_warning_given_once(paper) -> None:
    J = paper.J_a.copy()
    J[0, 1] = J[1, 0] = 0.0123
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        first = paper.replace(J_a=J, allow_nonphysical_inertia=True)
        first.replace(m_a=first.m_a)      # same tensor again: no second warning
    hits = [w for w in seen if issubclass(w.category, NonphysicalInertiaWarning)]
    assert len(hits) == 1
    assert "azimuth.inertia" in str(hits[0].message)
    assert "NON-PHYSICAL" in str(hits[0].message)


def _bad(tmp_path: Path, mutate) -> Path:
    raw = paper_raw()
    mutate(raw)
    return dump(raw, tmp_path / "bad.toml")


@pytest.mark.parametrize(
    ("mutate", "pattern"),
    [
        (lambda r: r["azimuth"].pop("mass"), r"missing field\(s\) \['azimuth\.mass'\]"),
        (lambda r: r["geometry"].update(r_xx=[0, 0, 0]), r"unknown field\(s\) \['geometry\.r_xx'\]"),
        (lambda r: r.update(colour="red"), r"unknown field\(s\) \['colour'\]"),
        (lambda r: r["geometry"].update(r_ab=[1.0, 2.0]), r"geometry\.r_ab must be a list of 3"),
        (lambda r: r["azimuth"].update(mass="heavy"), r"azimuth\.mass = 'heavy' must be a number"),
        (lambda r: r["elevation"].update(mass=0.0), r"elevation\.mass = 0\.0 out of range \(0, inf\) kg"),
        (lambda r: r["elevation"].update(mass=float("nan")), r"elevation\.mass = nan must be finite"),
        (lambda r: r["azimuth"].update(mass=float("inf")), r"azimuth\.mass = inf must be finite"),
        (lambda r: r["azimuth"].update(inertia=[[0.002, 1e-4, 0], [0, 0.004, 0], [0, 0, 0.002]]),
         r"azimuth\.inertia must be symmetric"),
        (lambda r: r["elevation"]["inertia"].update(xy=0.01),
         r"elevation\.inertia .*not positive definite.*allowed: a positive definite"),
        (lambda r: r["azimuth"]["inertia"].update(zz=0.01),
         r"azimuth\.inertia .*triangle inequality"),
        (lambda r: r["azimuth"].update(for_limit_deg=270.0), r"for_limit_deg = 270\.0 out of range \(0, 180\] deg"),
        (lambda r: r["geometry"].update(r_Ga=[0.0, 0.0, 57500.0]), r"geometry\.r_Ga .*mm out of range"),
        (lambda r: r.update(allow_nonphysical_inertia="yes"), r"must be true or false"),
    ],
)
def test_bad_table_rejected_with_file_and_field(tmp_path, mutate, pattern) -> None:
    path = _bad(tmp_path, mutate)
    with pytest.raises(ParameterError) as err:
        load_params(path)
    message = str(err.value)
    assert message.startswith("bad.toml"), message
    assert re.search(pattern, message), message


def test_nonphysical_tensor_allowed_knowingly(tmp_path) -> None:
    def mutate(r):
        r["elevation"]["inertia"].update(xy=0.01)
        r["allow_nonphysical_inertia"] = True
    path = _bad(tmp_path, mutate)
    with pytest.warns(NonphysicalInertiaWarning, match=r"elevation\.inertia"):
        params = load_params(path)
    assert params.J_m[0, 1] == 0.01


def test_unknown_table_name_lists_shipped_tables() -> None:
    with pytest.raises(ParameterError, match=r"no parameter table 'papr'.*'paper'"):
        load_params("papr")


def test_invalid_toml_names_file(tmp_path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("mass = = 3\n")
    with pytest.raises(ParameterError, match="broken.toml: not valid TOML"):
        load_params(path)


def _in_metres(r: dict) -> None:
    for key, vec in r["geometry"].items():
        r["geometry"][key] = [v * 1e-3 for v in vec]


@pytest.mark.parametrize(("mutate", "pattern"), [
    (_in_metres, r"geometry\.r_ab = .* is the largest offset .*0\.0575 mm.*written in metres\?"),
    (lambda r: r["azimuth"].update(mass=550.0),
     r"azimuth\.mass = 550 kg .*radius of gyration .* 2\.697 mm.*mass in grams instead of kg"),
    (lambda r: r["elevation"].update(inertia={k: v * 1e6 for k, v in r["elevation"]["inertia"].items()}),
     r"elevation\.mass = 1\.138 kg .*1\.21e\+03 times .*inertia in kg mm\^2"),
])
def test_unit_mistakes_are_caught_by_consistency(tmp_path, mutate, pattern) -> None:
    """Each table passes every fixed range; only the consistency checks see the mistake."""
    path = _bad(tmp_path, mutate)
    with pytest.raises(ParameterError, match=pattern) as err:
        load_params(path)
    assert str(err.value).startswith("bad.toml: ")
    assert str(err.value).endswith("(set allow_unusual_scale = true to run it anyway)")
    # a table that is unusual on purpose says so, and runs with a warning naming its line
    raw = tomllib.loads(path.read_text())
    raw["allow_unusual_scale"] = True
    dump(raw, path)
    with pytest.warns(UnusualScaleWarning, match="UNUSUAL SCALE") as seen:
        load_params(path)
    assert seen[0].filename == str(path) and seen[0].lineno > 1


def test_table_warnings_point_at_the_file_and_line_that_set_the_field() -> None:
    """Not at the generated dataclass __init__ ("<string>:15")."""
    with pytest.warns(NonphysicalInertiaWarning) as seen:
        load_params("paper", overrides="example2_distorted")
    path = TABLE_DIR / "example2_distorted.toml"
    assert seen[0].filename == str(path)
    assert path.read_text().splitlines()[seen[0].lineno - 1].startswith("inertia = { xy = 0.02")
    with pytest.warns(NonphysicalInertiaWarning) as seen:  # the Python API: the caller's line
        load_params("paper").replace(J_a=np.array([[1e-3, 2e-2, 0], [2e-2, 1e-3, 0], [0, 0, 1e-3]]),
                                     allow_nonphysical_inertia=True)
    assert seen[0].filename == __file__
