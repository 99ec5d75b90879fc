"""Signal files: a run streamed chunk by chunk into HDF5, readable while and after it runs.

Why HDF5 (through h5py): it is the format control engineers' tools already read (MATLAB's
``h5read``, Python, Julia, HDFView, pandas), it stores n-dimensional datasets in chunks that
grow by appending and are compressed one by one, and it keeps names, units and metadata as
attributes inside the file. The file is opened in single-writer/multiple-reader (SWMR) mode,
so every flushed chunk is on disk in a readable file while the run goes on, and a run that
is interrupted (an exception, Ctrl-C, a killed process) leaves a file that still opens and
holds every chunk written before. Parquet, the alternative, writes its footer only at the end:
an interrupted Parquet file does not open at all, and appending means new files.

Layout of one file (one run)::

    /                attrs: format, format_version, complete (bool), status, message,
                     samples, dt_s, axes, meta (JSON), events (JSON), metrics (JSON),
                     compression
    /t               (N,) float64, attrs unit = "s"
    /signals/<name>  (N, 2) float64 [azimuth, elevation], attrs unit, description

``complete`` is written ``False`` when the file is created and set ``True`` only after the
last sample; :func:`read_signals` reports it in ``meta["complete"]``.

Reading (:func:`open_for_reading`) never waits: a finished file opens as a plain HDF5 file,
and only a file a writer holds open (a running or killed run) in SWMR mode, where the HDF5
library retries unreadable metadata without end; a truncated file (shorter than the length
its superblock records) is refused before that.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

from .results import AXES, SIGNAL_UNITS, SimResult

__all__ = ["SIGNAL_UNITS", "FORMAT", "COMPRESSIONS", "SignalWriter", "read_signals",
           "write_signals", "bytes_per_sample", "open_for_reading", "HDF5_SIGNATURE"]

#: Value of the root attribute ``format``.
FORMAT = "gimbal-adrc signals"
_VERSION = 1
#: The first 8 bytes of an HDF5 file (its superblock's signature).
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
#: HDF5 chunk length [samples] of every dataset, and the writer's default flush size.
CHUNK_ROWS = 10_000
#: HDF5 filters of :class:`SignalWriter`: ``"gzip"`` (level 1 with byte shuffling: read by
#: every HDF5 tool, 0.63 of the raw size, 0.26 s of CPU per simulated minute of a run),
#: ``"lzf"`` (h5py's own filter: 0.65 of the raw size at half gzip's CPU, but MATLAB and
#: HDFView need a plugin to read it) and ``"none"`` (raw size, 10x cheaper than gzip; any
#: tool). Measured on the soak scenario (19 channels).
COMPRESSIONS: dict[str, dict[str, Any]] = {
    "gzip": {"compression": "gzip", "compression_opts": 1, "shuffle": True},
    "lzf": {"compression": "lzf", "shuffle": True},
    "none": {},
}


def bytes_per_sample(names: tuple[str, ...] | list[str]) -> int:
    """Uncompressed bytes of one sample of ``names`` (two float64 per channel, plus ``t``)."""
    return 8 * (1 + 2 * len(names))


class SignalWriter:
    """Chunk sink appending a run's signals to an HDF5 file (:data:`adaptive.loop.ChunkSink`).

    Samples are buffered and written every ``rows`` samples (one HDF5 chunk, compressed as
    ``compression`` says) and flushed; :meth:`close` writes the rest, the status, events and
    metrics, and marks the file complete. Used as a context manager, an exception leaves the
    file marked incomplete with everything received so far written.

    Parameters
    ----------
    path : str or Path
        File to create (replaced if it exists).
    names : sequence of str
        Channels, each (N, 2); units from :data:`SIGNAL_UNITS` ("unspecified" otherwise).
    dt : float
        Sample step [s]; sample ``k`` is at ``t = k dt``.
    meta : dict
        Run metadata (JSON-serialisable), stored as the ``meta`` attribute.
    rows : int, optional
        Samples per write and flush.
    compression : str, optional
        A key of :data:`COMPRESSIONS` (default ``"gzip"``); stored as the root attribute
        ``compression``. The values are the same float64 samples in every case.
    """

    def __init__(self, path: str | Path, names: tuple[str, ...] | list[str], dt: float,
                 meta: dict[str, Any], rows: int = CHUNK_ROWS,
                 compression: str = "gzip") -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression = {compression!r}; allowed: {list(COMPRESSIONS)}")
        self.path, self.names, self.dt, self.rows = Path(path), tuple(names), float(dt), rows
        self.samples = 0                    # written to the file
        self.received = 0                   # given to the sink
        self._buffer: list[dict[str, NDArray[np.float64]]] = []
        self._buffered = 0
        self._file = h5py.File(self.path, "w", libver="latest")
        f = self._file
        f.attrs.update({"format": FORMAT, "format_version": _VERSION, "complete": False,
                        "status": "running", "message": "", "samples": 0, "dt_s": self.dt,
                        "axes": list(AXES), "meta": json.dumps(meta, default=str),
                        "events": "[]", "metrics": "{}", "compression": compression})
        opts = COMPRESSIONS[compression]
        t = f.create_dataset("t", shape=(0,), maxshape=(None,), chunks=(rows,), dtype="f8",
                             **opts)
        t.attrs["unit"] = "s"
        group = f.create_group("signals", track_order=True)
        self._ds = {}
        for name in self.names:
            unit, what = SIGNAL_UNITS.get(name, ("unspecified", name))
            ds = group.create_dataset(name, shape=(0, len(AXES)), maxshape=(None, len(AXES)),
                                      chunks=(rows, len(AXES)), dtype="f8", **opts)
            ds.attrs.update({"unit": unit, "description": what, "columns": list(AXES)})
            self._ds[name] = ds
        self._t = t
        f.swmr_mode = True                  # readers see every flushed chunk

    def __call__(self, start: int, signals: dict[str, NDArray[np.float64]]) -> None:
        """Append the chunk of samples ``start .. start + m - 1``."""
        if start != self.received:
            raise ValueError(f"SignalWriter: chunk starts at sample {start}, expected "
                             f"{self.received} (chunks must arrive in order)")
        m = signals[self.names[0]].shape[0]
        self._buffer.append({k: signals[k] for k in self.names})
        self.received += m
        self._buffered += m
        if self._buffered >= self.rows:
            self._write()

    def _write(self) -> None:
        if not self._buffered:
            return
        a, b = self.samples, self.samples + self._buffered
        self._t.resize((b,))
        self._t[a:b] = np.arange(a, b, dtype=np.float64) * self.dt
        for name, ds in self._ds.items():
            ds.resize((b, len(AXES)))
            ds[a:b] = (self._buffer[0][name] if len(self._buffer) == 1
                       else np.vstack([c[name] for c in self._buffer]))
        self._buffer, self._buffered, self.samples = [], 0, b
        self._file.flush()

    def close(self, status: str = "ok", message: str = "", events: list[Any] | None = None,
              metrics: dict[str, Any] | None = None, complete: bool = True) -> Path:
        """Write what is buffered, then the run's outcome; mark the file complete (or not).

        Returns
        -------
        Path
            The file.
        """
        if self._file.id.valid:
            self._write()
            self._file.close()
        # without the file lock: a reader of the running file (SWMR, which holds a shared
        # lock) must not make the run fail at its end
        with h5py.File(self.path, "r+", libver="latest", locking=False) as f:
            f.attrs.update({"complete": bool(complete), "status": status, "message": message,
                            "samples": self.samples,
                            "events": json.dumps(events or [], default=str),
                            "metrics": json.dumps(metrics or {}, default=str)})
        return self.path

    def __enter__(self) -> SignalWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is not None and self._file.id.valid:
            self.close("interrupted", f"{exc_type.__name__}: {exc}", complete=False)


def write_signals(result: SimResult, path: str | Path,
                  metrics: dict[str, Any] | None = None) -> Path:
    """Write an in-memory result as a signal file (one pass of :class:`SignalWriter`)."""
    dt = float(result.meta.get("timing", {}).get("dt_s", 0.0)) or (
        float(result.t[1] - result.t[0]) if result.t.size > 1 else 1.0)
    with SignalWriter(path, list(result.signals), dt, result.meta) as writer:
        if result.t.size:
            writer(0, result.signals)
        return writer.close(result.status, result.message, result.events, metrics)


def _recorded_length(head: bytes) -> int | None:
    """The file length recorded in a version 2/3 superblock (what h5py writes with
    ``libver="latest"``), or None for another version."""
    if len(head) < 36 or head[8] not in (2, 3) or head[9] != 8:
        return None
    base, _, eof = struct.unpack_from("<3Q", head, 12)
    return int(base + eof)


def open_for_reading(path: str | Path) -> h5py.File:
    """Open a signal file for reading without ever waiting on it.

    Raises
    ------
    FileNotFoundError
        If there is no such file.
    ValueError
        If ``path`` is a folder, empty, not an HDF5 file, truncated or unreadable; the
        message names the file.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, not a signal file")
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(48)
    if not head:
        raise ValueError(f"{path}: empty file (0 bytes), not a signal file")
    if not head.startswith(HDF5_SIGNATURE):
        raise ValueError(f"{path}: not an HDF5 file (no HDF5 signature at its start)")
    recorded = _recorded_length(head)
    if recorded is not None and size < recorded:
        raise ValueError(f"{path}: truncated HDF5 file ({size} of the {recorded} bytes its "
                         "header records: an interrupted copy or a full disk?)")
    try:
        return h5py.File(path, "r", libver="latest")
    except OSError as exc:
        if "already open for write" not in str(exc):
            raise ValueError(f"{path}: unreadable HDF5 file ({exc})") from None
    try:    # a writer holds it open (running, or killed): read what it has flushed
        return h5py.File(path, "r", libver="latest", swmr=True)
    except OSError as exc:
        raise ValueError(f"{path}: unreadable HDF5 file ({exc})") from None


def read_signals(path: str | Path, names: tuple[str, ...] | list[str] | None = None,
                 every: int = 1) -> SimResult:
    """Read a signal file (complete or not) into memory.

    ``meta`` gains ``complete`` (False for an interrupted run: the file holds every chunk
    written before), ``metrics`` (as stored at the end) and ``units`` (channel -> unit).

    Parameters
    ----------
    path : str or Path
    names : sequence of str, optional
        Read only these channels (default: all).
    every : int, optional
        Read every ``every``-th sample (default 1: all), e.g. to fit an hour of a run.

    Raises
    ------
    FileNotFoundError
        If there is no such file.
    ValueError
        If the file is not a signal file (see :func:`open_for_reading`), or lacks a channel
        of ``names``.
    """
    path = Path(path)
    if not (isinstance(every, int) and every >= 1):
        raise ValueError(f"read_signals: every = {every!r} must be an integer >= 1")
    with open_for_reading(path) as f:
        try:
            if f.attrs.get("format") != FORMAT:
                raise ValueError(f"{path}: not a {FORMAT!r} file (format attribute "
                                 f"{f.attrs.get('format')!r})")
            group = f["signals"]
            missing = [k for k in names or () if k not in group]
            if missing:
                raise ValueError(f"{path}: no channel(s) {missing}; channels present: "
                                 f"{list(group)}")
            n = f["t"].shape[0]
            chosen = list(group) if names is None else list(names)
            signals = {name: group[name][:n:every] for name in chosen}
            meta = json.loads(f.attrs["meta"])
            meta.update({"complete": bool(f.attrs["complete"]),
                         "metrics": json.loads(f.attrs["metrics"]),
                         "units": {name: str(group[name].attrs["unit"]) for name in chosen}})
            return SimResult(t=f["t"][:n:every], signals=signals, meta=meta,
                             status=str(f.attrs["status"]),
                             message=str(f.attrs["message"]), events=json.loads(f.attrs["events"]))
        except (OSError, KeyError) as exc:  # opened, but its objects cannot be read
            raise ValueError(f"{path}: unreadable HDF5 file ({exc})") from None
