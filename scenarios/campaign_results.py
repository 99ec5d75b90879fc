"""Campaign results: one row per run, ``summary.json`` and the grid margins.

A run's row is written as one unit, so a table is consistent by construction:

``results.journal``
    Rows recorded since the last compaction, one complete JSON line per run (the run's
    :class:`scenarios.campaign_runs.RunRecord`; floats written exactly), appended with one
    ``write`` and flushed to disk as each task completes. Its first line names the campaign
    hash. An interruption (``kill -9``, power loss) can only cut the last line short; such a
    line is dropped on the next open, with a note, and its run is run again.
``results.h5``
    The compacted table: one structured dataset ``rows`` (one record per run, sorted by run
    id), so every column has the same length. It is rewritten from the table's rows into a
    temporary file and renamed over the old one (atomic), at the end of every
    ``gimbal campaign`` call and on opening a table whose journal holds rows; then the
    journal is emptied. An interruption leaves the old file or the new one, never a mix.

Columns (fields of ``rows``): ``run_id`` (int64), ``status``, ``message`` (strings),
``values/<name>`` (the drawn value of each varied quantity, file units; names as strings),
and per controller ``<controller>/status``, ``<controller>/message`` and
``<controller>/<metric>`` (2,) [azimuth, elevation] for each of
:data:`scenarios.campaign_runs.METRICS` (``nan`` unless the run reached the end). Root
attributes: ``campaign``, ``campaign_hash``, ``controllers``, ``variables`` (JSON), ``axes``.

A table belongs to one campaign hash: opening it (or its journal) for another campaign is
refused, as is a damaged journal line before the last, a table of the older
one-dataset-per-column layout (its columns' lengths are reported) and a table another
process is writing. A run id whose row is ``ok`` or ``diverged`` is never written again; an
``error`` row is replaced when its run is retried.
"""

from __future__ import annotations

import fcntl
import json
import logging
import math
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

from codegen.validation import ParameterError

from .campaign import Campaign
from .campaign_runs import METRICS, STATUSES, RunRecord

__all__ = ["ResultsTable", "CampaignResults", "read_results", "summarize", "grid_margins",
           "RESULTS_FILE", "JOURNAL_FILE", "PERCENTILES"]

log = logging.getLogger(__name__)
RESULTS_FILE = "results.h5"
JOURNAL_FILE = "results.journal"
#: The compaction's temporary file (renamed over ``results.h5`` when complete).
_PARTIAL = ".results.h5.partial"
#: MTE percentiles of the summary.
PERCENTILES = (50, 95)
_STR = h5py.string_dtype()
_AXES = ("azimuth", "elevation")
_MOVE = "move it away or use another --out"


def _text(values: Any) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in values]


def _row_dtype(controllers: tuple[str, ...], variables: list[tuple[str, bool]]) -> np.dtype:
    """The structured row: run id, status, message, values, per-controller outcome."""
    fields: list[tuple[Any, ...]] = [("run_id", "<i8"), ("status", _STR), ("message", _STR)]
    fields += [(f"values/{name}", "<f8" if numeric else _STR) for name, numeric in variables]
    for ctrl in controllers:
        fields += [(f"{ctrl}/status", _STR), (f"{ctrl}/message", _STR)]
        fields += [(f"{ctrl}/{m}", "<f8", (2,)) for m in METRICS]
    return np.dtype(fields)


def _to_rows(records: list[RunRecord], dtype: np.dtype) -> NDArray[np.void]:
    rows = np.zeros(len(records), dtype)
    for k, r in enumerate(records):
        row = rows[k]
        row["run_id"], row["status"], row["message"] = r.run_id, r.status, r.message
        for name, value in r.values.items():
            row[f"values/{name}"] = value if dtype[f"values/{name}"].kind == "f" else str(value)
        for ctrl, c in r.controllers.items():
            row[f"{ctrl}/status"], row[f"{ctrl}/message"] = c["status"], c["message"]
            for m in METRICS:
                row[f"{ctrl}/{m}"] = c[m]
    return rows


def _from_rows(rows: NDArray[np.void], controllers: tuple[str, ...]) -> list[RunRecord]:
    names = [n.removeprefix("values/") for n in rows.dtype.names or ()
             if n.startswith("values/")]

    def value(x: Any) -> Any:
        return x.decode() if isinstance(x, bytes) else float(x) if isinstance(
            x, np.floating) else str(x)

    out = []
    for row in rows:
        out.append(RunRecord(
            int(row["run_id"]), {n: value(row[f"values/{n}"]) for n in names},
            value(row["status"]), value(row["message"]),
            {c: {"status": value(row[f"{c}/status"]), "message": value(row[f"{c}/message"]),
                 **{m: [float(x) for x in row[f"{c}/{m}"]] for m in METRICS}}
             for c in controllers}))
    return out


def _merge(rows: dict[int, RunRecord], record: RunRecord) -> bool:
    """Add ``record`` unless its run already has a result (an ``error`` row is replaced)."""
    old = rows.get(record.run_id)
    if old is not None and old.status != "error":
        return False
    rows[record.run_id] = record
    return True


def _check_record(d: Any, where: str, controllers: tuple[str, ...], names: set[str]
                  ) -> RunRecord:
    """A journal line's row, with every column present (else the line is damaged)."""
    try:
        record = RunRecord(**d)
        ok = (isinstance(record.run_id, int) and record.status in STATUSES
              and set(record.values) == names and set(record.controllers) == set(controllers)
              and all(c["status"] in STATUSES and all(len(c[m]) == 2 for m in METRICS)
                      for c in record.controllers.values()))
    except (TypeError, KeyError):
        ok = False
    if not ok:
        raise ParameterError(f"{where}: not a complete row of this campaign (run_id, status, "
                             f"message, values {sorted(names)}, controllers "
                             f"{list(controllers)} with {list(METRICS)})")
    return record


def _legacy_problem(f: h5py.File) -> str:
    lengths: dict[str, int] = {}
    f.visititems(lambda name, obj: lengths.__setitem__(name, obj.shape[0])
                 if isinstance(obj, h5py.Dataset) and obj.shape else None)
    if len(set(lengths.values())) > 1:
        by_length: dict[int, list[str]] = {}
        for name, n in lengths.items():
            by_length.setdefault(n, []).append(name)
        parts = "; ".join(f"{n} rows: {', '.join(sorted(names)[:4])}"
                          + (f" and {len(names) - 4} more" if len(names) > 4 else "")
                          for n, names in sorted(by_length.items()))
        return (f"damaged: its columns have unequal lengths ({parts}), an append cut short; "
                "its rows cannot be trusted")
    return f"a table of the older one-dataset-per-column layout ({len(lengths)} columns)"


class ResultsTable:
    """The results table of one campaign in ``path`` (``<out>/results.h5``, with its journal
    beside it; created on first use), open for writing until :meth:`close`.

    ``done`` holds the run ids with a result (``ok``, ``diverged``), ``errors`` those whose
    row is an ``error`` (retried on resume), ``notes`` what was repaired on opening.

    Raises
    ------
    ParameterError
        If the table or its journal holds the results of another campaign (another hash),
        is damaged beyond its last journal line, is not a results table, or another process
        has it open.
    """

    def __init__(self, path: Path, campaign: Campaign) -> None:
        self.path = Path(path)
        self.journal = self.path.with_name(JOURNAL_FILE)
        self.campaign = campaign
        self.notes: list[str] = []
        self._dtype = _row_dtype(campaign.controllers,
                                 [(v.name, v.numeric) for v in campaign.variables])
        partial = self.path.with_name(_PARTIAL)
        self._lock = os.open(self.path.with_name(".results.lock"), os.O_RDWR | os.O_CREAT,
                             0o644)
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self._lock)
            raise ParameterError(f"{self.path.parent}: another gimbal campaign is writing "
                                 "into this folder; wait for it or use another --out") from None
        try:
            if partial.exists():
                partial.unlink()
                self._note(f"{partial}: removed an unfinished compaction (the table and "
                           "journal beside it are complete)")
            self._rows: dict[int, RunRecord] = {}
            if self.path.exists():
                for r in self._read_table():
                    self._rows[r.run_id] = r
            replayed = self._read_journal()
            if replayed or not self.path.exists() or not self.journal.exists():
                self.compact()                  # also writes a deleted journal's header
        except BaseException:
            self.close()
            raise

    def _note(self, text: str) -> None:
        log.warning("%s", text)
        self.notes.append(text)

    def _refuse_hash(self, where: Path, digest: Any) -> None:
        if digest != self.campaign.digest:
            raise ParameterError(
                f"{where}: holds results of another campaign (hash {digest!r}, this one "
                f"{self.campaign.digest!r}: the campaign, its scenarios, their tables, the "
                "nets or the code changed); use another --out to keep both")

    def _read_table(self) -> list[RunRecord]:
        try:
            with h5py.File(self.path, "r") as f:
                digest = f.attrs.get("campaign_hash")
                if "rows" not in f:
                    if digest is None:
                        raise ParameterError(f"{self.path}: not a results table (no rows); "
                                             f"{_MOVE}")
                    raise ParameterError(f"{self.path}: {_legacy_problem(f)}; not read, "
                                         f"nothing changed: {_MOVE}")
                self._refuse_hash(self.path, digest)
                rows = f["rows"][:]
        except OSError as exc:
            raise ParameterError(f"{self.path}: not a readable results table ({exc}); "
                                 f"{_MOVE}") from None
        if rows.dtype.names != self._dtype.names:
            raise ParameterError(f"{self.path}: its columns {list(rows.dtype.names)} are not "
                                 f"this campaign's; {_MOVE}")
        return _from_rows(rows, self.campaign.controllers)

    def _read_journal(self) -> int:
        """Merge the journal's rows; returns how many there were (0: nothing to compact)."""
        if not self.journal.exists():
            return 0
        data = self.journal.read_bytes()
        lines = data.split(b"\n")
        complete, tail = lines[:-1], lines[-1]
        names = {v.name for v in self.campaign.variables}
        rows = []
        for k, line in enumerate(complete):
            where = f"{self.journal}: line {k + 1}"
            try:
                d = json.loads(line)
            except ValueError as exc:
                raise ParameterError(f"{where} is damaged ({exc}); not read, nothing "
                                     f"changed: {_MOVE}") from None
            if k == 0:
                self._refuse_hash(self.journal, d.get("campaign_hash")
                                  if isinstance(d, dict) else None)
                continue
            rows.append(_check_record(d, where, self.campaign.controllers, names))
        if tail:
            self._note(f"{self.journal}: dropped an incomplete last row ({len(tail)} bytes "
                       "written when the campaign was interrupted); its run is run again")
        if not complete:
            return 1 if tail else 0
        for r in rows:
            _merge(self._rows, r)
        return len(rows) + bool(tail)

    @property
    def done(self) -> set[int]:
        """Run ids with a result (``ok`` or ``diverged``)."""
        return {i for i, r in self._rows.items() if r.status != "error"}

    @property
    def errors(self) -> set[int]:
        """Run ids whose row is an ``error`` (a resume retries them)."""
        return {i for i, r in self._rows.items() if r.status == "error"}

    def __len__(self) -> int:
        return len(self._rows)

    def append(self, records: list[RunRecord]) -> list[RunRecord]:
        """Record runs (one journal line each, flushed to disk); returns those written.

        A run that already has a result (a task Dask ran twice) is not written again; an
        ``error`` row is replaced by its retry.
        """
        new = [r for r in records if _merge(self._rows, r)]
        if new:
            blob = b"".join(json.dumps(asdict(r)).encode() + b"\n" for r in new)
            fd = os.open(self.journal, os.O_WRONLY | os.O_APPEND)
            try:
                os.write(fd, blob)
                os.fsync(fd)
            finally:
                os.close(fd)
        return new

    def compact(self) -> None:
        """Write every row to ``results.h5`` (temporary file, renamed over it) and empty the
        journal."""
        c = self.campaign
        partial = self.path.with_name(_PARTIAL)
        rows = _to_rows([self._rows[i] for i in sorted(self._rows)], self._dtype)
        with h5py.File(partial, "w") as f:
            f.attrs.update({"campaign": c.name, "campaign_hash": c.digest,
                            "controllers": json.dumps(list(c.controllers)),
                            "variables": json.dumps([
                                {"name": v.name, "targets": list(v.targets), "how": v.how,
                                 "kind": v.kind, "spec": v.spec} for v in c.variables]),
                            "axes": json.dumps(list(_AXES))})
            f.create_dataset("rows", data=rows, maxshape=(None,))
        _fsync(partial)
        os.replace(partial, self.path)
        header = self.journal.with_name(JOURNAL_FILE + ".new")
        header.write_bytes(json.dumps({"campaign_hash": c.digest}).encode() + b"\n")
        _fsync(header)
        os.replace(header, self.journal)

    def close(self) -> None:
        """Release the folder for other processes."""
        if self._lock >= 0:
            os.close(self._lock)
            self._lock = -1

    def __enter__(self) -> ResultsTable:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@dataclass
class CampaignResults:
    """A results table read back, rows sorted by run id."""

    campaign_hash: str
    controllers: tuple[str, ...]
    run_id: NDArray[np.int64]
    status: list[str]
    message: list[str]
    values: dict[str, NDArray[Any]]
    """Per varied quantity: float64 values, or names (object array)."""
    metrics: dict[str, dict[str, Any]]
    """Per controller: ``status``, ``message`` (lists) and each metric, shape (N, 2)."""

    def rows(self, ids: Any) -> NDArray[np.intp]:
        """Row indices of the given run ids that the table holds."""
        return np.flatnonzero(np.isin(self.run_id, np.asarray(list(ids), dtype=np.int64)))


def read_results(path: Path) -> CampaignResults:
    """Read a compacted results table (:class:`ResultsTable`), rows sorted by run id."""
    try:
        with h5py.File(path, "r") as f:
            if "rows" not in f:
                raise ParameterError(f"{path}: {_legacy_problem(f)}; not read")
            rows = f["rows"][:]
            digest = str(f.attrs["campaign_hash"])
            controllers = tuple(json.loads(f.attrs["controllers"]))
    except OSError as exc:
        raise ParameterError(f"{path}: not a readable results table ({exc})") from None
    rows = rows[np.argsort(rows["run_id"], kind="stable")]
    values: dict[str, NDArray[Any]] = {}
    for name in rows.dtype.names:
        if name.startswith("values/"):
            col = rows[name]
            values[name.removeprefix("values/")] = (
                col.astype(np.float64) if col.dtype.kind == "f"
                else np.array(_text(col), dtype=object))
    metrics = {c: {"status": _text(rows[f"{c}/status"]), "message": _text(rows[f"{c}/message"]),
                   **{m: np.array(rows[f"{c}/{m}"], dtype=np.float64) for m in METRICS}}
               for c in controllers}
    return CampaignResults(digest, controllers, rows["run_id"].astype(np.int64),
                           _text(rows["status"]), _text(rows["message"]), values, metrics)


def _number(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def summarize(campaign: Campaign, results: CampaignResults, ids: list[int]) -> dict[str, Any]:
    """``summary.json`` of the runs ``ids``: counts, failures with ids and messages, MTE
    percentiles per controller and axis over the completed runs, and the share of the
    requested runs that completed within ``tolerance_deg`` (per axis and on both)."""
    rows = results.rows(ids)
    status = [results.status[i] for i in rows]
    missing = sorted(set(ids) - {int(i) for i in results.run_id[rows]})
    failed = [{"run_id": int(results.run_id[i]), "status": results.status[i],
               "message": results.message[i]} for i in rows if results.status[i] != "ok"]
    tol = np.array(campaign.tolerance_deg)
    per_controller: dict[str, Any] = {}
    for ctrl in campaign.controllers:
        mte = results.metrics[ctrl]["mte_deg"][rows]
        ok = np.array([results.metrics[ctrl]["status"][i] == "ok" for i in rows], dtype=bool)
        within = ok[:, None] & (np.nan_to_num(mte, nan=np.inf) <= tol)
        axes: dict[str, Any] = {}
        for j, axis in enumerate(_AXES):
            done = mte[ok, j]
            axes[axis] = {
                **{f"p{p}": _number(np.percentile(done, p)) if done.size else None
                   for p in PERCENTILES},
                "max": _number(done.max()) if done.size else None,
                "mean": _number(done.mean()) if done.size else None,
                "share_within_tolerance": float(within[:, j].sum()) / max(len(ids), 1)}
        per_controller[ctrl] = {
            "mte_deg": axes, "completed": int(ok.sum()),
            "share_within_tolerance_both": float(within.all(axis=1).sum()) / max(len(ids), 1)}
    return {"campaign": campaign.name, "description": campaign.description,
            "campaign_hash": campaign.digest, "runs": len(ids),
            "completed": status.count("ok"), "diverged": status.count("diverged"),
            "errors": status.count("error"), "missing": missing, "failed": failed,
            "tolerance_deg": dict(zip(_AXES, campaign.tolerance_deg, strict=True)),
            "controllers": per_controller}


def grid_margins(campaign: Campaign) -> dict[str, Any] | None:
    """Linear-loop margins (:func:`analysis.linear_loop.adrc_loop_from_gains`) of the ADRC at
    each grid point whose grid varies ADRC gains; ``None`` when no grid does.

    Returns ``{"points": [{grid values..., "mode": ..., "azimuth": {...}, "elevation": {...}},
    ...]}`` with per axis ``stable``, ``phase_margin_deg``, ``gain_margin_db``,
    ``delay_margin_s``, ``ms`` (``None`` where undefined), in the point's timing mode. A point
    is the grid values alone: the distributions stay at their nominal values.
    """
    from adaptive.controllers import AdrcController
    from analysis.linear_loop import adrc_loop_from_gains, axis_plant

    from .campaign_runs import prepare_run

    if "adrc" not in campaign.controllers or not any(
            t.startswith("controller.adrc.") for v in campaign.grids for t in v.targets):
        return None
    points = []
    cache: dict[str, dict[str, Any]] = {}
    grid_only = replace(campaign, variables=campaign.grids)
    for cell in range(campaign.grid_size):
        values = grid_only.draw(cell)
        point: dict[str, Any] = dict(values)
        try:
            setup, controllers = prepare_run(grid_only, values)
        except ParameterError as exc:
            point["error"] = str(exc)
            points.append(point)
            continue
        ctrl = controllers["adrc"]
        assert isinstance(ctrl, AdrcController)
        lc = setup.loop_config
        point["mode"] = lc.mode
        dt = lc.dt if lc.mode == "discrete" else None
        delay = lc.delay_steps if lc.mode == "discrete" else 0
        for j, axis in enumerate(_AXES):
            motor = setup.plant.hardware.motors[j]
            key = json.dumps([ctrl.gains[j].to_dict(), motor.current_bandwidth, dt, delay],
                             sort_keys=True)
            if key not in cache:
                r = adrc_loop_from_gains(ctrl.gains[j], axis_plant(motor), dt, delay)
                cache[key] = {"stable": bool(r.stable),
                              "phase_margin_deg": _number(r.phase_margin_deg),
                              "gain_margin_db": _number(r.gain_margin_db),
                              "delay_margin_s": _number(r.delay_margin_s),
                              "ms": _number(r.ms)}
            point[axis] = cache[key]
        points.append(point)
    return {"points": points}
