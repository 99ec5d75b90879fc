"""Campaign results: one row per run in an HDF5 table, ``summary.json`` and the grid margins.

The table (``results.h5``) is columnar, one resizable dataset per column, appended a task's
runs at a time and closed after each append, so an interrupted campaign leaves a file that
opens and holds every run finished before (the same choice and reasons as the long runs'
signal files, :mod:`adaptive.signal_file`). Columns, row ``i`` of each being one run:

``run_id`` (int64), ``status``, ``message`` (strings), ``values/<name>`` (the drawn value of
each varied quantity, file units; scenario names as strings), and per controller
``<controller>/status``, ``<controller>/message`` and ``<controller>/<metric>`` of shape
(N, 2) [azimuth, elevation] for each of :data:`scenarios.campaign_runs.METRICS` (``nan``
unless the run reached the end). Root attributes: ``campaign``, ``campaign_hash``,
``controllers``, ``variables`` (JSON), ``axes``. Rows are in completion order;
:func:`read_results` returns them sorted by run id.

A table belongs to one campaign hash: opening it for another campaign is refused, and the
run ids it holds are the runs that a resumed campaign skips.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

from codegen.validation import ParameterError

from .campaign import Campaign
from .campaign_runs import METRICS, RunRecord

__all__ = ["ResultsTable", "CampaignResults", "read_results", "summarize", "grid_margins",
           "RESULTS_FILE", "PERCENTILES"]

RESULTS_FILE = "results.h5"
#: MTE percentiles of the summary.
PERCENTILES = (50, 95)
_STR = h5py.string_dtype()
_AXES = ("azimuth", "elevation")


def _text(values: Any) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in values]


def _sorted_text(dataset: Any, order: NDArray[np.intp]) -> list[str]:
    text = _text(dataset[:])
    return [text[i] for i in order]


class ResultsTable:
    """The appendable results table of one campaign in ``path`` (created on first use).

    Raises
    ------
    ParameterError
        If ``path`` holds the results of another campaign (another hash), or is not a
        results table.
    """

    def __init__(self, path: Path, campaign: Campaign) -> None:
        self.path = Path(path)
        self.campaign = campaign
        if self.path.exists():
            try:
                with h5py.File(self.path, "r") as f:
                    digest = f.attrs.get("campaign_hash")
                    ids = f["run_id"][:] if "run_id" in f else np.zeros(0, dtype=np.int64)
            except OSError as exc:
                raise ParameterError(f"{self.path}: not a readable results table ({exc}); "
                                     "move it away or use another --out") from None
            if digest != campaign.digest:
                raise ParameterError(
                    f"{self.path}: holds results of another campaign (hash {digest!r}, this "
                    f"one {campaign.digest!r}: the file or its scenarios changed); use another "
                    "--out to keep both")
            self.done: set[int] = {int(i) for i in ids}
        else:
            self._create()
            self.done = set()

    def _create(self) -> None:
        c = self.campaign
        with h5py.File(self.path, "w") as f:
            f.attrs.update({"campaign": c.name, "campaign_hash": c.digest,
                            "controllers": json.dumps(list(c.controllers)),
                            "variables": json.dumps([
                                {"name": v.name, "targets": list(v.targets), "how": v.how,
                                 "kind": v.kind, "spec": v.spec} for v in c.variables]),
                            "axes": json.dumps(list(_AXES))})
            f.create_dataset("run_id", (0,), np.int64, maxshape=(None,), chunks=(1024,))
            for name in ("status", "message"):
                f.create_dataset(name, (0,), _STR, maxshape=(None,), chunks=(1024,))
            for v in c.variables:
                dtype = np.float64 if v.numeric else _STR
                f.create_dataset(f"values/{v.name}", (0,), dtype, maxshape=(None,),
                                 chunks=(1024,))
            for ctrl in c.controllers:
                for name in ("status", "message"):
                    f.create_dataset(f"{ctrl}/{name}", (0,), _STR, maxshape=(None,),
                                     chunks=(1024,))
                for m in METRICS:
                    d = f.create_dataset(f"{ctrl}/{m}", (0, 2), np.float64,
                                         maxshape=(None, 2), chunks=(1024, 2))
                    d.attrs["axes"] = json.dumps(list(_AXES))

    def append(self, records: list[RunRecord]) -> list[RunRecord]:
        """Append the records of runs not yet in the table; returns those appended.

        A run id already present (a task Dask ran twice) is not written again.
        """
        new: list[RunRecord] = []
        seen = set(self.done)
        for r in records:
            if r.run_id not in seen:
                new.append(r)
                seen.add(r.run_id)
        if not new:
            return []
        columns: dict[str, Any] = {
            "run_id": np.array([r.run_id for r in new], dtype=np.int64),
            "status": [r.status for r in new], "message": [r.message for r in new]}
        for v in self.campaign.variables:
            col = [r.values[v.name] for r in new]
            columns[f"values/{v.name}"] = (np.array(col, dtype=np.float64) if v.numeric
                                           else [str(x) for x in col])
        for ctrl in self.campaign.controllers:
            for name in ("status", "message"):
                columns[f"{ctrl}/{name}"] = [r.controllers[ctrl][name] for r in new]
            for m in METRICS:
                columns[f"{ctrl}/{m}"] = np.array([r.controllers[ctrl][m] for r in new],
                                                  dtype=np.float64).reshape(-1, 2)
        with h5py.File(self.path, "a") as f:
            n0 = f["run_id"].shape[0]
            for name, data in columns.items():
                d = f[name]
                d.resize(n0 + len(new), axis=0)
                d[n0:] = data
        self.done.update(r.run_id for r in new)
        return new


@dataclass
class CampaignResults:
    """A results table read back, rows sorted by run id."""

    campaign_hash: str
    controllers: tuple[str, ...]
    run_id: NDArray[np.int64]
    status: list[str]
    message: list[str]
    values: dict[str, NDArray[Any]]
    """Per varied quantity: float64 values, or scenario names (object array)."""
    metrics: dict[str, dict[str, Any]]
    """Per controller: ``status``, ``message`` (lists) and each metric, shape (N, 2)."""

    def rows(self, ids: Any) -> NDArray[np.intp]:
        """Row indices of the given run ids that the table holds."""
        return np.flatnonzero(np.isin(self.run_id, np.asarray(list(ids), dtype=np.int64)))


def read_results(path: Path) -> CampaignResults:
    """Read a results table (:class:`ResultsTable`), rows sorted by run id."""
    with h5py.File(path, "r") as f:
        order = np.argsort(f["run_id"][:], kind="stable")
        controllers = tuple(json.loads(f.attrs["controllers"]))
        values: dict[str, NDArray[Any]] = {}
        for name, d in f["values"].items():
            data = d[:]
            values[name] = (data[order] if data.dtype.kind == "f"
                            else np.array(_text(data), dtype=object)[order])
        metrics: dict[str, dict[str, Any]] = {}
        for ctrl in controllers:
            g = f[ctrl]
            metrics[ctrl] = {n: _sorted_text(g[n], order) for n in ("status", "message")}
            metrics[ctrl].update({m: g[m][:][order] for m in METRICS})
        return CampaignResults(str(f.attrs["campaign_hash"]), controllers,
                               f["run_id"][:][order], _sorted_text(f["status"], order),
                               _sorted_text(f["message"], order), values, metrics)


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

    Returns ``{"points": [{grid values..., "azimuth": {...}, "elevation": {...}}, ...]}`` with
    per axis ``stable``, ``phase_margin_deg``, ``gain_margin_db``, ``delay_margin_s``, ``ms``
    (``None`` where undefined), in the scenario's timing mode.
    """
    from adaptive.controllers import AdrcController
    from analysis.linear_loop import adrc_loop_from_gains, axis_plant

    from .campaign_runs import prepare_run

    if "adrc" not in campaign.controllers or not any(
            t.startswith("controller.adrc.") for v in campaign.grids for t in v.targets):
        return None
    points = []
    cache: dict[str, dict[str, Any]] = {}
    for cell in range(campaign.grid_size):
        values = campaign.draw(cell)
        point: dict[str, Any] = {v.name: values[v.name] for v in campaign.grids}
        try:
            setup, controllers = prepare_run(campaign, values)
        except ParameterError as exc:
            point["error"] = str(exc)
            points.append(point)
            continue
        ctrl = controllers["adrc"]
        assert isinstance(ctrl, AdrcController)
        lc = setup.loop_config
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
    return {"mode": campaign.scenarios[campaign.base].timing["mode"], "points": points}
