"""Gimbal parameter tables: TOML in table units (mm, kg, kg m^2, deg) -> validated SI objects.

This module is the one place where parameters enter the code base. A table is a TOML file
under ``codegen/tables/`` (named by its stem) or any path. Every key is required, unknown keys
are errors, and each error names the file, the field, the value and the allowed range.

Table layout (units as written in the file)::

    description = "..."
    allow_nonphysical_inertia = false   # true lets Example 2's Jxy = 0.02 through, with a warning
    allow_unusual_scale = false         # true runs a table that fails the unit checks, warning

    [environment]
    g = 9.80665                         # gravity [m/s^2], >= 0

    [geometry]                          # Table I [mm]
    r_ab = [31.625, 0.0, -57.5]         # r_a/b: A from B, in b
    r_ma = [0.0, 44.5, 57.5]            # r_m/a: M from A, in a
    r_Ga = [0.0, 0.0, 57.5]             # r_Ga/a: CoG of a from A, in a
    r_Gm = [0.0, -44.5, 0.0]            # r_Gm/m: CoG of m from M, in m

    [azimuth]                           # body a, Table II "yaw gimbal"
    mass = 0.55                         # [kg]
    for_limit_deg = 45.0                # field-of-regard half range [deg]
    inertia = { xx = 0.002, yy = 0.004, zz = 0.002, xy = 0.0, xz = 0.0, yz = 0.0 }  # [kg m^2]
    # or the full tensor: inertia = [[Jxx, Jxy, Jxz], [Jyx, Jyy, Jyz], [Jzx, Jzy, Jzz]]

    [elevation]                         # body m, Table II "pitch gimbal"
    ...

A second table (``overrides``) or a dict may replace any subset of these entries; it is
merged key by key and the result is validated as a whole.

Unit mistakes are caught by consistency, not only by fixed ranges: a geometry whose largest
offset is below 1 mm was written in metres, and each body's radius of gyration
``sqrt(trace(J) / (2 m))`` (the RMS distance of its mass from its CoG) must lie within
:data:`GYRATION_RATIO` times the geometry's scale (the largest offset), which masses in grams or
inertias in kg mm^2 miss by factors of 30 and 1000.
"""

from __future__ import annotations

import dataclasses
import hashlib
import sys
import warnings
from collections.abc import Mapping, Sequence
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import validation as check
from .validation import ParameterError, merge_tables, read_table

__all__ = [
    "GimbalParams",
    "ParameterError",
    "NonphysicalInertiaWarning",
    "UnusualScaleWarning",
    "load_params",
    "table_path",
    "available_tables",
    "PARAM_NAMES",
]

TABLE_DIR = Path(__file__).resolve().parent / "tables"

#: Order of the entries of ``GimbalParams.to_vector()``: the CasADi functions' input ``p``.
PARAM_NAMES: tuple[str, ...] = (
    "g",
    "m_a",
    "m_m",
    *(f"r_ab_{c}" for c in "xyz"),
    *(f"r_ma_{c}" for c in "xyz"),
    *(f"r_Ga_{c}" for c in "xyz"),
    *(f"r_Gm_{c}" for c in "xyz"),
    *(f"J_a_{c}" for c in ("xx", "yy", "zz", "xy", "xz", "yz")),
    *(f"J_m_{c}" for c in ("xx", "yy", "zz", "xy", "xz", "yz")),
)

_INERTIA_KEYS = ("xx", "yy", "zz", "xy", "xz", "yz")
_BODY_KEYS = {"mass", "for_limit_deg", "inertia"}
_TOP_KEYS = {"description", "allow_nonphysical_inertia", "allow_unusual_scale", "environment",
             "geometry", "azimuth", "elevation"}
_GEOMETRY_KEYS = ("r_ab", "r_ma", "r_Ga", "r_Gm")
#: Tables print inertias to one significant figure, so a principal-moment triangle that is
#: closed on paper (Jxx + Jzz = Jyy for the azimuth ring) opens by O(off-diagonal^2) once the
#: small products of inertia are added. This relative slack (of the trace) absorbs that.
TRIANGLE_SLACK = 1e-3
#: Largest CoG offset or joint distance accepted [m]: the bodies are camera gimbals.
MAX_DISTANCE_M = 2.0
#: A geometry whose largest offset is below this [m] was written in metres, not mm.
MIN_SCALE_M = 1e-3
#: A nonzero offset below :data:`MIN_SCALE_M` and shorter than this share of the largest is
#: taken for one written in metres: such a vector is at most 1/1000 of the largest (a
#: balanced CoG 0.2 mm off an axis of a 57.5 mm gimbal is 1/290 of it and passes).
METRES_RATIO = 2e-3
#: Allowed range of (radius of gyration) / (geometry scale) of each body [-]. The paper's
#: bodies have 1.5 and 1.2; grams instead of kg give 1/32 of that, kg mm^2 instead of
#: kg m^2 give 1000 times, metres written as mm 1000 times.
GYRATION_RATIO = (0.1, 10.0)


#: (field, tensor) pairs already warned about: the non-physical warning is given once.
_WARNED: set[tuple[str, bytes]] = set()
#: The table files (path or None for a dict, contents) that :func:`load_params` is reading.
_TABLE_FILES: ContextVar[Sequence[tuple[Path | None, Mapping[str, Any]]]] = ContextVar(
    "_TABLE_FILES", default=())


class NonphysicalInertiaWarning(UserWarning):
    """An inertia tensor no rigid body can have was accepted because the table allows it."""


class UnusualScaleWarning(UserWarning):
    """A table that fails the unit-consistency checks was accepted because it says so."""


@dataclass(frozen=True)
class GimbalParams:
    """Rigid-body parameters of the two-axis gimbal, in SI (see MODEL.md).

    Build it with :func:`load_params`; derive variants with :meth:`replace`, which validates
    the result again. Arrays are read-only copies.
    """

    g: float
    """Gravity magnitude [m/s^2]; gravity is ``[0, 0, +g]`` in the NED frame o."""
    m_a: float
    """Mass of the outer (azimuth) gimbal a [kg]."""
    m_m: float
    """Mass of the inner (elevation) gimbal m [kg]."""
    r_ab: NDArray[np.float64]
    """Joint point A from base point B, in b [m] (Table I, r_a/b)."""
    r_ma: NDArray[np.float64]
    """Joint point M from A, in a [m] (Table I, r_m/a)."""
    r_Ga: NDArray[np.float64]
    """CoG of a from A, in a [m] (Table I, r_Ga/a)."""
    r_Gm: NDArray[np.float64]
    """CoG of m from M, in m [m] (Table I, r_Gm/m)."""
    J_a: NDArray[np.float64]
    """Inertia tensor of a about its CoG, in a [kg m^2] (3x3, symmetric)."""
    J_m: NDArray[np.float64]
    """Inertia tensor of m about its CoG, in m [kg m^2] (3x3, symmetric)."""
    for_limits: NDArray[np.float64]
    """Field-of-regard half ranges ``[azimuth, elevation]`` [rad] (Table II)."""
    allow_nonphysical_inertia: bool = False
    """Accept inertia tensors that are not positive definite or break the triangle inequality."""
    allow_unusual_scale: bool = False
    """Accept masses, inertias and offsets that fail the unit-consistency checks (warning)."""
    source: str = "<dict>"
    """Where the parameters came from (file names), used in error messages."""

    def __post_init__(self) -> None:
        for name in ("r_ab", "r_ma", "r_Ga", "r_Gm", "J_a", "J_m", "for_limits"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        _validate(self)

    def replace(self, **changes: Any) -> GimbalParams:
        """Return a new, validated object with the given fields changed (SI units).

        Parameters
        ----------
        **changes
            Field names of this class and their new values, e.g. ``r_Ga=[0, -0.01, 0.0575]``.

        Raises
        ------
        ParameterError
            If a name is not a field or the result fails validation.
        """
        fields = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - fields)
        if unknown:
            raise ParameterError(
                f"{self.source}: unknown parameter(s) {unknown}; allowed: {sorted(fields)}")
        changes.setdefault("source", f"{self.source} (replaced {sorted(changes)})")
        return dataclasses.replace(self, **changes)

    def ideal(self) -> GimbalParams:
        """The nominal model of the paper's ideal CTM: the same table without products of inertia.

        Returns
        -------
        GimbalParams
            A copy whose inertia tensors keep only their diagonals.
        """
        return self.replace(J_a=np.diag(np.diag(self.J_a)), J_m=np.diag(np.diag(self.J_m)),
                            source=f"{self.source} (ideal: diagonal inertia)")

    def to_vector(self) -> NDArray[np.float64]:
        """Parameter vector ``p`` in the order of :data:`PARAM_NAMES` (the CasADi input)."""
        def sym6(J: NDArray[np.float64]) -> list[float]:
            return [J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]]

        return np.array([self.g, self.m_a, self.m_m, *self.r_ab, *self.r_ma, *self.r_Ga,
                         *self.r_Gm, *sym6(self.J_a), *sym6(self.J_m)], dtype=np.float64)

    def digest(self) -> str:
        """Short SHA-256 of the parameter vector and limits (identifies a parameter set)."""
        data = np.concatenate([self.to_vector(), self.for_limits]).tobytes()
        return hashlib.sha256(data).hexdigest()[:16]


def available_tables() -> list[str]:
    """Names of the tables shipped in ``codegen/tables``."""
    return sorted(p.stem for p in TABLE_DIR.glob("*.toml"))


def table_path(table: str | Path, folder: Path = TABLE_DIR, where: str = "") -> Path:
    """Resolve a shipped table name (``"paper"``) or a path to an existing ``.toml`` file.

    ``where`` names the field that referenced it (e.g. a scenario's ``plant.params``).

    Raises
    ------
    ParameterError
        If neither a shipped table nor an existing file has that name.
    """
    return check.table_path(table, folder, where=where)


Override = str | Path | Mapping[str, Any]


def load_params(table: str | Path = "paper",
                overrides: Override | Sequence[Override] | None = None) -> GimbalParams:
    """Load a parameter table, apply optional overrides, validate and convert to SI.

    Parameters
    ----------
    table : str or Path
        A shipped table name (see :func:`available_tables`) or a path to a ``.toml`` file.
    overrides : str, Path, mapping, a sequence of these, or None
        Further tables (names or paths) or dicts in the same layout and units as the table;
        their entries replace those of ``table`` key by key, in order (e.g. Example 2's
        distortions).

    Returns
    -------
    GimbalParams
        Frozen, validated parameters in SI units.

    Raises
    ------
    ParameterError
        On a missing or unknown key, a wrong type or shape, or an out-of-range value; the
        message names the file, the field, the value and the allowed range.

    Examples
    --------
    >>> p = load_params("paper")
    >>> float(p.r_Ga[2])
    0.0575
    """
    path = table_path(table)
    raw = read_table(path)
    source = path.name
    if overrides is None:
        layers: list[Override] = []
    elif isinstance(overrides, str | Path | Mapping):
        layers = [overrides]
    else:
        layers = list(overrides)
    files: list[tuple[Path | None, Mapping[str, Any]]] = [(path, raw)]
    for layer in layers:
        if isinstance(layer, Mapping):
            opath, extra, extra_src = None, dict(layer), "<overrides dict>"
        else:
            opath = table_path(layer)
            extra, extra_src = read_table(opath), opath.name
        _check_keys(extra, extra_src, partial=True)
        files.append((opath, extra))
        raw = merge_tables(raw, extra)
        source = f"{source} + {extra_src}"
    token = _TABLE_FILES.set(files)  # table warnings point at the file and line of the field
    try:
        return _from_table(raw, source)
    finally:
        _TABLE_FILES.reset(token)


def _field_location(files: Sequence[tuple[Path | None, Mapping[str, Any]]], field: str
                    ) -> tuple[Path, int] | None:
    """The last table file that sets ``field`` (``"azimuth.inertia"``), and the line."""
    section, _, key = field.rpartition(".")
    for path, table in reversed(files):
        sub = table.get(section, {}) if section else table
        if not isinstance(sub, Mapping) or key not in sub:
            continue
        return None if path is None else (path, check.field_line(path, field))
    return None


def _check_keys(raw: Mapping[str, Any], source: str, partial: bool) -> None:
    expected: dict[str, set[str]] = {
        "environment": {"g"}, "geometry": set(_GEOMETRY_KEYS),
        "azimuth": _BODY_KEYS, "elevation": _BODY_KEYS,
    }
    check.require_keys(raw, _TOP_KEYS, source, partial=partial)
    for section, keys in expected.items():
        if section not in raw:
            continue
        sub = raw[section]
        check.require_keys(sub, keys, source, section=section, partial=partial)
        inertia = sub.get("inertia")
        if section in ("azimuth", "elevation") and isinstance(inertia, Mapping):
            check.require_keys(inertia, _INERTIA_KEYS, source, section=f"{section}.inertia",
                               partial=partial)


def _inertia(value: Any, source: str, field: str) -> NDArray[np.float64]:
    """An inertia entry: the six entries ``{xx, yy, zz, xy, xz, yz}`` or a full 3x3 list."""
    if isinstance(value, Mapping):
        check.require_keys(value, _INERTIA_KEYS, source, section=field)
        e = {k: check.number(value[k], f"{source}: {field}.{k}") for k in _INERTIA_KEYS}
        return np.array([[e["xx"], e["xy"], e["xz"]],
                         [e["xy"], e["yy"], e["yz"]],
                         [e["xz"], e["yz"], e["zz"]]])
    if not isinstance(value, list) or len(value) != 3 or any(
            not isinstance(row, list) or len(row) != 3 for row in value):
        raise ParameterError(
            f"{source}: {field} must be a table {{xx, yy, zz, xy, xz, yz}} or a 3x3 list of "
            f"numbers, got {value!r}")
    return np.array([[check.number(v, f"{source}: {field}[{i}][{j}]") for j, v in enumerate(row)]
                     for i, row in enumerate(value)])


def _from_table(raw: dict[str, Any], source: str) -> GimbalParams:
    _check_keys(raw, source, partial=True)
    sections = ("environment", "geometry", "azimuth", "elevation")
    absent = [k for k in sections if k not in raw]
    if absent:
        name = source.split(" + ")[0]
        stem = name.removesuffix(".toml")
        raise ParameterError(
            f"{name} is an overrides table, not a full parameter table (with its overrides it "
            f"has no {', '.join(f'[{k}]' for k in absent)}): apply it on top of a full table, "
            f"e.g. load_params(\"paper\", overrides=\"{stem}\") or, in a scenario, "
            f"params = \"paper\" with params_overrides = [\"{stem}\"]")
    _check_keys(raw, source, partial=False)
    allow = check.boolean(raw["allow_nonphysical_inertia"], f"{source}: allow_nonphysical_inertia")
    unusual = check.boolean(raw["allow_unusual_scale"], f"{source}: allow_unusual_scale")
    check.string(raw["description"], f"{source}: description")
    geo = raw["geometry"]
    vectors = {k: check.numbers(geo[k], f"{source}: geometry.{k}", 3, "xyz") * 1e-3
               for k in _GEOMETRY_KEYS}
    bodies = {}
    for section in ("azimuth", "elevation"):
        body = raw[section]
        J = _inertia(body["inertia"], source, f"{section}.inertia")
        hi = 180.0 if section == "azimuth" else 90.0
        bodies[section] = (
            check.number(body["mass"], f"{source}: {section}.mass"),
            J,
            check.number(body["for_limit_deg"], f"{source}: {section}.for_limit_deg", 0.0, hi,
                         lo_open=True, unit="deg"),
        )
    return GimbalParams(
        g=check.number(raw["environment"]["g"], f"{source}: environment.g"),
        m_a=bodies["azimuth"][0], m_m=bodies["elevation"][0],
        r_ab=vectors["r_ab"], r_ma=vectors["r_ma"], r_Ga=vectors["r_Ga"], r_Gm=vectors["r_Gm"],
        J_a=bodies["azimuth"][1], J_m=bodies["elevation"][1],
        for_limits=np.deg2rad([bodies["azimuth"][2], bodies["elevation"][2]]),
        allow_nonphysical_inertia=allow, allow_unusual_scale=unusual, source=source,
    )


_FIELD_IN_TABLE = {"m_a": "azimuth.mass", "m_m": "elevation.mass", "J_a": "azimuth.inertia",
                   "J_m": "elevation.inertia", "g": "environment.g"}


def _validate(p: GimbalParams) -> None:
    src = p.source
    check.number(p.g, f"{src}: environment.g", 0.0, 100.0, unit="m/s^2")
    for name in ("m_a", "m_m"):
        check.number(getattr(p, name), f"{src}: {_FIELD_IN_TABLE[name]}", 0.0, lo_open=True,
                     unit="kg")
    for name in _GEOMETRY_KEYS:
        vec = getattr(p, name)
        if vec.shape != (3,) or not np.all(np.isfinite(vec)):
            raise ParameterError(f"{src}: geometry.{name} must be 3 finite numbers, got {vec}")
        if np.max(np.abs(vec)) > MAX_DISTANCE_M:
            raise ParameterError(
                f"{src}: geometry.{name} = {(vec * 1e3).tolist()} mm out of range |x| <= "
                f"{MAX_DISTANCE_M * 1e3:g} mm for a camera gimbal (micrometres written as mm?)")
    if p.for_limits.shape != (2,) or not np.all((p.for_limits > 0) & (p.for_limits <= np.pi)):
        raise ParameterError(
            f"{src}: for_limits = {p.for_limits} rad must be 2 values in (0, pi]")
    for name in ("J_a", "J_m"):
        _validate_inertia(getattr(p, name), src, _FIELD_IN_TABLE[name],
                          p.allow_nonphysical_inertia)
    _validate_scale(p)


def _validate_scale(p: GimbalParams) -> None:
    """Unit mistakes by consistency: offsets below 1 mm, radii of gyration far off the geometry."""
    src = p.source
    largest = {k: float(np.max(np.abs(getattr(p, k)))) for k in _GEOMETRY_KEYS}
    where = max(largest, key=lambda k: largest[k])
    scale = largest[where]
    if scale == 0.0:  # every offset zero: coincident axes, nothing to compare against
        return
    if scale < MIN_SCALE_M:
        _accept_or_raise(
            f"{src}: geometry.{where} = {(getattr(p, where) * 1e3).tolist()} mm is the largest "
            f"offset of the geometry, {scale * 1e3:.4g} mm; a gimbal below {MIN_SCALE_M * 1e3:g}"
            " mm is not plausible: written in metres? (geometry is in mm)",
            p.allow_unusual_scale, f"geometry.{where}", getattr(p, where))
        return
    for name, size in largest.items():     # one vector in metres among the others in mm
        if 0.0 < size < MIN_SCALE_M and size < METRES_RATIO * scale:
            _accept_or_raise(
                f"{src}: geometry.{name} = {(getattr(p, name) * 1e3).tolist()} mm is "
                f"{scale / size:.3g} times shorter than geometry.{where} ({scale * 1e3:.4g} mm)"
                f" and below {MIN_SCALE_M * 1e3:g} mm: written in metres? (geometry is in mm)",
                p.allow_unusual_scale, f"geometry.{name}", getattr(p, name))
    lo, hi = GYRATION_RATIO
    for body, m, J in (("azimuth", p.m_a, p.J_a), ("elevation", p.m_m, p.J_m)):
        trace = float(np.trace(J))
        radius = float(np.sqrt(trace / (2.0 * m)))
        ratio = radius / scale
        if lo <= ratio <= hi:
            continue
        likely = ("mass in grams instead of kg, or inertia too small" if ratio < lo else
                  "inertia in kg mm^2 (or g cm^2) instead of kg m^2, or mass too small")
        _accept_or_raise(
            f"{src}: {body}.mass = {m:g} kg with {body}.inertia (trace {trace:.4g} kg m^2) "
            f"gives a radius of gyration sqrt(trace / (2 m)) = {radius * 1e3:.4g} mm, "
            f"{ratio:.3g} times the geometry's scale {scale * 1e3:.4g} mm (geometry.{where}); "
            f"allowed ratio [{lo:g}, {hi:g}]: {likely}?",
            p.allow_unusual_scale, f"{body}.mass" if ratio < lo else f"{body}.inertia",
            [m, trace, scale])


def _accept_or_raise(text: str, allowed: bool, field: str, values: ArrayLike) -> None:
    """A unit-consistency failure: an error, or (``allow_unusual_scale``) a warning once."""
    if not allowed:
        raise ParameterError(text + " (set allow_unusual_scale = true to run it anyway)")
    _warn_once(UnusualScaleWarning(
        f"UNUSUAL SCALE accepted because allow_unusual_scale = true: {text}"), field,
        np.asarray(values, dtype=np.float64).tobytes())


def _warn_once(warning: Warning, field: str, values: bytes) -> None:
    """Warn once per field and values: at the table line that set the field while
    :func:`load_params` reads tables, else at the first caller outside this module (not at
    the generated dataclass ``__init__``)."""
    key = (field, values)
    if key in _WARNED:
        return
    _WARNED.add(key)
    where = _field_location(_TABLE_FILES.get(), field)
    if where is not None:
        if where[0].resolve().parent == TABLE_DIR:     # a shipped table that means it
            kind, _, rest = str(warning).partition(" accepted because ")
            flag, _, rest = rest.partition(": ")
            warning = type(warning)(f"{kind} on purpose in the shipped {where[0].name} "
                                    f"({flag}): {rest}")
        warnings.warn_explicit(warning, type(warning), str(where[0]), where[1], module=__name__)
        return
    level, frame = 1, cast(FrameType | None, sys._getframe(0))
    internal = (__file__, dataclasses.__file__)
    while frame is not None and (frame.f_code.co_filename in internal
                                 or frame.f_code.co_filename.startswith("<")):
        frame, level = frame.f_back, level + 1
    warnings.warn(warning, stacklevel=level)


def _validate_inertia(J: NDArray[np.float64], src: str, field: str, allow: bool) -> None:
    if J.shape != (3, 3) or not np.all(np.isfinite(J)):
        raise ParameterError(f"{src}: {field} must be a finite 3x3 tensor, got {J}")
    if not np.allclose(J, J.T, rtol=0.0, atol=1e-15):
        raise ParameterError(f"{src}: {field} must be symmetric, got {J.tolist()}")
    if np.any(np.diag(J) <= 0):
        raise ParameterError(
            f"{src}: {field} diagonal {np.diag(J).tolist()} kg m^2 must be > 0")
    eig = np.linalg.eigvalsh(J)
    problems = []
    if eig[0] <= 0:
        problems.append(f"not positive definite (principal moments {eig.tolist()} kg m^2)")
    slack = TRIANGLE_SLACK * float(np.trace(J))
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        if eig[i] + eig[j] < eig[k] - slack:
            problems.append(
                f"breaks the triangle inequality: principal moments {eig[i]:.6g} + "
                f"{eig[j]:.6g} < {eig[k]:.6g} kg m^2")
            break
    if not problems:
        return
    text = f"{src}: {field} = {J.tolist()} " + " and ".join(problems)
    if not allow:
        raise ParameterError(
            text + "; allowed: a positive definite tensor with principal moments satisfying "
            "J1 + J2 >= J3 (set allow_nonphysical_inertia = true to run it anyway)")
    _warn_once(NonphysicalInertiaWarning(
        f"NON-PHYSICAL INERTIA accepted because allow_nonphysical_inertia = true: {text}"), field,
        J.tobytes())


def as_vector(params: GimbalParams | ArrayLike) -> NDArray[np.float64]:
    """Parameter vector of a :class:`GimbalParams` or an array already in that order."""
    if isinstance(params, GimbalParams):
        return params.to_vector()
    vec = np.asarray(params, dtype=np.float64)
    if vec.shape[0] != len(PARAM_NAMES):
        raise ParameterError(
            f"parameter vector must have {len(PARAM_NAMES)} rows ({PARAM_NAMES}), got "
            f"shape {vec.shape}")
    return vec
