"""Checks shared by every table loader: one wording for each kind of mistake.

Every parameter, hardware, controller, scenario, reference and base-motion table is read with
:func:`read_table`, merged with :func:`merge_tables`, and checked with the functions here, so
a mistake reads the same wherever it is made. Each check takes ``where``, the place the value
came from, written ``"<file>: <section>.<field>"`` (e.g. ``"example1.toml: timing.dt_s"``),
and raises :class:`ParameterError` naming it, the value and what is allowed:

==========================  ==================================================================
mistake                     message
==========================  ==================================================================
not a table                 ``<where> must be a table with keys [...], got <value>``
key missing                 ``<where>: missing field(s) [...]``
key unknown                 ``<where>: unknown field(s) [...]; allowed: [...]``
not a number                ``<where> = <value> must be a number``
not finite                  ``<where> = <value> must be finite``
out of range                ``<where> = <value> out of range (lo, hi] <unit>[; <hint>]``
not a whole number          ``<where> = <value> must be a whole number``
not true/false              ``<where> = <value> must be true or false``
not a string                ``<where> = <value> must be a string``
wrong list                  ``<where> must be a list of n numbers [names], got <value>``
not one of a set            ``<where> = <value>; allowed: [...]``
==========================  ==================================================================

This module is the lowest layer of the code base (it imports nothing of the project), so the
codegen, adaptive and scenarios loaders all use it without reaching into one another.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Collection, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["ParameterError", "read_table", "merge_tables", "table_path", "field_line",
           "require_keys",
           "number", "integer", "boolean", "string", "numbers", "choice", "interval"]


class ParameterError(ValueError):
    """A table or option is malformed or out of range (the message names where and why)."""


def read_table(path: Path) -> dict[str, Any]:
    """Parse a TOML file; a syntax error becomes a :class:`ParameterError` naming the file."""
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from exc


def merge_tables(base: Mapping[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with the entries of ``extra`` replacing its own, key by key (recursively)."""
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


def table_path(table: Any, folder: Path, what: str = "parameter table", where: str = ""
               ) -> Path:
    """Resolve a shipped table name (a stem in ``folder``) or a path to an existing ``.toml``.

    ``where`` names the field that referenced the table (``"example1.toml: plant.params"``).

    Raises
    ------
    ParameterError
        If ``table`` is not a string or path, or neither a shipped table nor an existing file
        has that name.
    """
    shipped_names = sorted(p.stem for p in folder.glob("*.toml"))
    prefix = f"{where} = {table!r}: " if where else ""
    if not isinstance(table, str | Path) or not str(table):
        raise ParameterError(f"{prefix}a {what} is a name {shipped_names} or a .toml path")
    path = Path(table)
    if path.suffix == ".toml" and path.is_file():
        return path.resolve()
    shipped = folder / f"{table}.toml"
    if shipped.is_file():
        return shipped
    raise ParameterError(f"{prefix}no {what} {str(table)!r}: not a file and not one of the "
                         f"shipped tables {shipped_names}")


def field_line(path: Path, field: str) -> int:
    """Line number of ``field`` (``"azimuth.inertia"``, ``"motor.azimuth"``) in a TOML file:
    its ``key = ...`` line in its section, or its ``[section]`` header; 1 if not found."""
    section, _, key = field.rpartition(".")
    current = ""
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        header = re.fullmatch(r"\[\s*([^\]]+?)\s*\]", text)
        if header:
            current = header.group(1)
            if current == field:
                return number
        elif current == section and re.match(rf"{re.escape(key)}\s*[=.]", text):
            return number
    return 1


def require_keys(d: Any, keys: Collection[str], where: str, *, section: str = "",
                 optional: Collection[str] = (), partial: bool = False) -> None:
    """Raise unless ``d`` is a table holding exactly ``keys`` (plus any of ``optional``).

    Parameters
    ----------
    d : Any
        The value to check.
    keys, optional : collection of str
        Required and optional keys.
    where : str
        The table's source (a file name, or ``"<file>: <section>"``), quoted in the message.
    section : str
        Dotted path of ``d`` inside the file (``"geometry"``); keys are reported as
        ``section.key``.
    partial : bool
        Accept missing keys (an overrides table replaces only some entries).

    Raises
    ------
    ParameterError
        If ``d`` is not a mapping, or a key is unknown or missing.
    """
    allowed = set(keys) | set(optional)
    prefix = f"{section}." if section else ""
    if not isinstance(d, Mapping):
        what = f"{where}: {section}" if section else where
        raise ParameterError(f"{what} must be a table with keys {sorted(allowed)}, got {d!r}")
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ParameterError(f"{where}: unknown field(s) {[prefix + k for k in unknown]}; "
                             f"allowed: {sorted(prefix + k for k in allowed)}")
    missing = sorted(set(keys) - set(d))
    if missing and not partial:
        raise ParameterError(f"{where}: missing field(s) {[prefix + k for k in missing]}")


def interval(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    """The range ``(lo, hi]`` as text (``inf`` for a missing bound)."""
    left = "(-inf" if lo is None else f"{'(' if lo_open else '['}{lo:g}"
    right = "inf)" if hi is None else f"{hi:g}{')' if hi_open else ']'}"
    return f"{left}, {right}"


def number(value: Any, where: str, lo: float | None = None, hi: float | None = None, *,
           lo_open: bool = False, hi_open: bool = False, unit: str = "", hint: str = "") -> float:
    """``value`` as a finite float within ``[lo, hi]`` (ends open as asked).

    Booleans are refused (TOML ``true`` is not 1). ``unit`` and ``hint`` (the likely mistake)
    are added to the range message.

    Raises
    ------
    ParameterError
        If ``value`` is not a real number, not finite or out of range.
    """
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ParameterError(f"{where} = {value!r} must be a number")
    x = float(value)
    if not math.isfinite(x):
        raise ParameterError(f"{where} = {value!r} must be finite")
    below = lo is not None and (x < lo or (lo_open and x == lo))
    above = hi is not None and (x > hi or (hi_open and x == hi))
    if below or above:
        unit_text = f" {unit}" if unit else ""
        raise ParameterError(f"{where} = {value!r} out of range "
                             f"{interval(lo, hi, lo_open, hi_open)}{unit_text}"
                             + (f"; {hint}" if hint else ""))
    return x


def integer(value: Any, where: str, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int within ``[lo, hi]``; floats such as ``2.0`` are refused.

    Raises
    ------
    ParameterError
        If ``value`` is not a whole number or out of range.
    """
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ParameterError(f"{where} = {value!r} must be a whole number")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ParameterError(f"{where} = {value!r} out of range "
                             f"{interval(lo, hi, False, False)}")
    return int(value)


def boolean(value: Any, where: str) -> bool:
    """``value`` if it is ``true`` or ``false``.

    Raises
    ------
    ParameterError
        Otherwise.
    """
    if not isinstance(value, bool):
        raise ParameterError(f"{where} = {value!r} must be true or false")
    return value


def string(value: Any, where: str) -> str:
    """``value`` if it is a non-empty string.

    Raises
    ------
    ParameterError
        Otherwise.
    """
    if not isinstance(value, str) or not value:
        raise ParameterError(f"{where} = {value!r} must be a string")
    return value


def numbers(value: Any, where: str, n: int, names: Iterable[str] | None = None,
            **bounds: Any) -> NDArray[np.float64]:
    """A list of ``n`` numbers, each checked by :func:`number` with ``bounds``.

    ``names`` label the entries in the message (``[azimuth, elevation]``); entries are
    reported as ``where[i]``.

    Raises
    ------
    ParameterError
        If ``value`` is not a list of ``n`` entries, or an entry fails :func:`number`.
    """
    if not isinstance(value, list | tuple) or len(value) != n:
        label = f" [{', '.join(names)}]" if names is not None else ""
        raise ParameterError(f"{where} must be a list of {n} numbers{label}, got {value!r}")
    return np.array([number(v, f"{where}[{i}]", **bounds) for i, v in enumerate(value)])


def choice(value: Any, where: str, allowed: Collection[str]) -> str:
    """``value`` if it is one of ``allowed``.

    Raises
    ------
    ParameterError
        Otherwise, listing the allowed values.
    """
    if not isinstance(value, str) or value not in allowed:
        raise ParameterError(f"{where} = {value!r}; allowed: {sorted(allowed)}")
    return value
