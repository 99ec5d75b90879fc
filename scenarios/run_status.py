"""The status file of a ``gimbal run`` folder, ``run.json``: do its files come from one run?

A run writes ``run.json`` before its first output file, with ``complete = false`` and
``status = "running"``, and replaces it when it ends: ``"ok"`` or ``"diverged"``
(``complete = true``), ``"interrupted"`` (Ctrl-C) or ``"failed"`` (an error), each with the
files the run wrote. Before that it removes what the folder's previous run wrote (the files
its ``run.json`` lists) and the summary files (:data:`SUMMARY_FILES`), so that no file of an
earlier run can be taken for one of this run. Files that no run wrote are left alone.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["STATUS_FILE", "SUMMARY_FILES", "RunFolder", "read_status"]

STATUS_FILE = "run.json"
#: Written at the end of a run from all its controllers: removed when a new run starts.
SUMMARY_FILES = ("metrics.json", "metrics.md", "resources.json")


def read_status(folder: Path) -> dict[str, Any] | None:
    """The ``run.json`` of ``folder`` (None if there is none or it is not a JSON object)."""
    try:
        status = json.loads((folder / STATUS_FILE).read_text())
    except (OSError, ValueError):
        return None
    return status if isinstance(status, dict) else None


class RunFolder:
    """The status of one run in its output folder (see the module docstring)."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.started_ns: int | None = None
        self.header: dict[str, Any] = {}

    def start(self, scenario: str, controllers: Sequence[str], duration_s: float) -> list[Path]:
        """Remove the previous run's files and mark the folder as running; returns the files
        removed."""
        previous = read_status(self.folder) or {}
        listed = previous.get("files", [])
        names = {*(n for n in listed if isinstance(n, str) and Path(n).name == n),
                 *SUMMARY_FILES}
        removed = []
        for name in sorted(names):
            path = self.folder / name
            if path.is_file():
                path.unlink()
                removed.append(path)
        self.header = {"scenario": scenario, "controllers": list(controllers),
                       "duration_s": duration_s, "pid": os.getpid(),
                       "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        self._write("running", "", complete=False)
        # the file system's clock, which stamps the outputs too (coarser than time.time_ns)
        self.started_ns = (self.folder / STATUS_FILE).stat().st_mtime_ns
        return removed

    def finish(self, status: str, message: str = "") -> None:
        """Record how the run ended (``"ok"``, ``"diverged"``: complete; ``"interrupted"``,
        ``"failed"``: not) and the files it wrote."""
        self._write(status, message, complete=status in ("ok", "diverged"))

    def _written(self) -> list[str]:
        """The files of the folder this run wrote (or rewrote); none before it started."""
        if self.started_ns is None:
            return []
        return sorted(p.name for p in self.folder.iterdir()
                      if p.is_file() and p.name != STATUS_FILE
                      and p.stat().st_mtime_ns >= self.started_ns)

    def _write(self, status: str, message: str, complete: bool) -> None:
        record = {**self.header, "complete": complete, "status": status, "message": message,
                  "files": self._written()}
        tmp = self.folder / f".{STATUS_FILE}.tmp"
        tmp.write_text(json.dumps(record, indent=2) + "\n")
        os.replace(tmp, self.folder / STATUS_FILE)
