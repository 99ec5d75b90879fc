"""Content-addressed cache of the generated model: serialized CasADi functions and compiled C.

An entry lives in ``<cache root>/<kind>/<digest>/`` (``kind``: ``codegen`` or ``loops``); the
digest hashes the source files that define it, the build options and the CasADi and sympy
versions, so any change to them makes a new entry. ``manifest.json`` is written last and
lists the SHA-256 of every artifact: an entry
whose manifest is missing, unreadable or does not match its files (an interrupted build, a
truncated or edited file) is rebuilt, never used.

Several processes may share the cache. Building holds an exclusive lock (``fcntl.flock`` on
``.<digest>.lock`` beside the entry), and a process that waited for it uses the entry the
other one built. An entry is built in a temporary folder and moved into place in one
``rename``; an existing entry is never deleted in place: a rebuild replaces its files one
by one with ``rename`` (manifest last), so a process loading it meanwhile reads either the
old or the new file, each complete.

The cache root is ``$GIMBAL_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/gimbal-adrc`` (by default
``~/.cache/gimbal-adrc``): outside the source tree.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import json
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import casadi as ca

__all__ = ["cache_root", "source_digest", "CacheEntry", "load_or_build", "compile_c",
           "cpu_id", "compiler_identity"]

log = logging.getLogger(__name__)
MANIFEST = "manifest.json"


def cache_root() -> Path:
    """Root folder of all caches (``$GIMBAL_CACHE_DIR`` or the user cache folder)."""
    env = os.environ.get("GIMBAL_CACHE_DIR")
    if env:
        return Path(env).expanduser().resolve()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return (base / "gimbal-adrc").resolve()


def source_digest(files: Iterable[Path], options: Mapping[str, Any]) -> str:
    """SHA-256 (first 16 hex digits) of source files, options and tool versions."""
    h = hashlib.sha256()
    for path in sorted(files):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    h.update(json.dumps(dict(options), sort_keys=True).encode())
    versions = f"casadi {metadata.version('casadi')} sympy {metadata.version('sympy')}"
    h.update(versions.encode())
    return h.hexdigest()[:16]


def cpu_id() -> str:
    """This machine's CPU: architecture, model name and instruction-set flags (hashed).

    Code compiled with ``-march=native`` is only valid on a CPU with the same instruction
    sets, so such code is keyed by this.
    """
    fields: dict[str, str] = {"machine": platform.machine()}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key in ("model name", "flags", "Features", "CPU part") and key not in fields:
                fields[key] = value.strip()
    except OSError:
        fields["processor"] = platform.processor()
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=4)
def _compiler_version(gcc: str) -> str:
    proc = subprocess.run([gcc, "--version"], capture_output=True, text=True, check=False)
    return proc.stdout.splitlines()[0] if proc.stdout else ""


def compiler_identity(flags: Iterable[str]) -> dict[str, str | list[str]]:
    """What besides the source shapes a compiled library: compiler, its version, the flags,
    and the CPU (:func:`cpu_id`) when a flag tunes the code to it (``-march=native`` etc.)."""
    flags = list(flags)
    gcc = shutil.which("gcc") or shutil.which("cc") or ""
    native = any(f.startswith(("-march=native", "-mcpu=native", "-mtune=native"))
                 for f in flags)
    return {"compiler": gcc, "version": _compiler_version(gcc) if gcc else "",
            "flags": flags, "cpu": cpu_id() if native else ""}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class CacheEntry:
    """One verified cache folder: artifact paths and the manifest's metadata."""

    def __init__(self, folder: Path, manifest: dict[str, Any]) -> None:
        self.folder = folder
        self.manifest = manifest

    def path(self, name: str) -> Path:
        """Absolute path of artifact ``name`` (raises KeyError if the entry has none)."""
        if name not in self.manifest["files"]:
            raise KeyError(f"cache entry {self.folder} has no artifact {name!r}")
        return self.folder / name


@contextlib.contextmanager
def _build_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``path`` (created if missing; released on exit, also
    by the kernel if the process dies)."""
    with path.open("a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _move_into_place(tmp: Path, folder: Path, names: list[str]) -> None:
    """Make the built folder ``tmp`` the entry ``folder``: one ``rename`` if there is none
    yet; else each file renamed over its old version (the manifest, last in ``names``, after
    the artifacts), so that no reader of the old entry ever finds a file missing."""
    if not folder.exists():
        os.rename(tmp, folder)
        return
    for name in names:
        os.replace(tmp / name, folder / name)
    for stale in folder.iterdir():
        if stale.is_file() and stale.name not in names:
            stale.unlink()


def _verify(folder: Path, quiet: bool = False) -> CacheEntry | None:
    """The entry in ``folder`` if its manifest lists every file with its hash (``quiet``:
    no warning, for the first look of a process that will check again under the lock)."""
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
        files = manifest["files"]
        for name, digest in files.items():
            if _sha256(folder / name) != digest:
                if quiet:
                    return None
                log.warning("cache entry %s: %s does not match its manifest; rebuilding",
                            folder, name)
                return None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        if folder.exists() and not quiet:
            log.warning("cache entry %s is incomplete or unreadable (%s); rebuilding",
                        folder, exc)
        return None
    return CacheEntry(folder, manifest)


def load_or_build(digest: str, build: Callable[[Path], dict[str, Any]],
                  force: bool = False, kind: str = "codegen") -> tuple[CacheEntry, bool]:
    """Return the verified entry for ``digest``, building it first if needed.

    Parameters
    ----------
    digest : str
        Key of the entry (see :func:`source_digest`).
    build : callable
        ``build(folder) -> metadata``: writes the artifacts into the empty ``folder`` and returns
        JSON-serialisable metadata. The manifest (hashes and metadata) is added afterwards and
        the folder is moved into place atomically.
    force : bool
        Rebuild even if a valid entry exists.
    kind : str
        Sub-folder of the cache root (``codegen`` for the model, ``loops`` for closed loops).

    Returns
    -------
    entry : CacheEntry
    built : bool
        True if this call built the entry.
    """
    root = cache_root() / kind
    folder = root / digest
    if not force:
        entry = _verify(folder, quiet=True)
        if entry is not None:
            return entry, False
    root.mkdir(parents=True, exist_ok=True)
    with _build_lock(root / f".{digest}.lock"):
        if not force:       # another process may have built it while this one waited
            entry = _verify(folder)
            if entry is not None:
                return entry, False
        tmp = Path(tempfile.mkdtemp(prefix=f".{digest}-", dir=root))
        try:
            meta = build(tmp)
            files = {p.name: _sha256(p) for p in sorted(tmp.iterdir()) if p.is_file()}
            manifest = {"digest": digest, "files": files, **meta}
            (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2))
            _move_into_place(tmp, folder, [*files, MANIFEST])
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        entry = _verify(folder)
    if entry is None:
        raise RuntimeError(f"cache entry {folder} failed verification right after its build")
    return entry, True


def compile_c(functions: Iterable[ca.Function], folder: Path, stem: str,
              flags: Iterable[str], extra_source: str = "") -> dict[str, Any]:
    """Generate C for ``functions`` into ``folder/stem.c`` and compile ``folder/stem.so``.

    ``extra_source`` (C code calling the generated functions) is written to
    ``folder/stem_extra.c`` and linked into the same library.

    Without a C compiler (``gcc`` or ``cc`` on the PATH), or if compiling fails, no library is
    written and the returned metadata says why; callers then fall back to the serialized
    functions.

    Returns
    -------
    dict
        ``compiled`` (bool), ``compiler`` (path or ""), ``compile_s`` [s] and
        ``compiler_error`` (the end of the compiler's stderr, or "no C compiler found").
    """
    gen = ca.CodeGenerator(f"{stem}.c", {"with_header": False})
    for fn in functions:
        gen.add(fn)
    gen.generate(str(folder) + "/")
    sources = [f"{stem}.c"]
    if extra_source:
        (folder / f"{stem}_extra.c").write_text(extra_source)
        sources.append(f"{stem}_extra.c")
    gcc = shutil.which("gcc") or shutil.which("cc")
    if not gcc:
        return {"compiled": False, "compiler": "", "compile_s": 0.0,
                "compiler_error": "no C compiler found"}
    t0 = time.perf_counter()
    proc = subprocess.run([gcc, *flags, *sources, "-o", f"{stem}.so", "-lm"], cwd=folder,
                          capture_output=True, text=True, check=False)
    ok = proc.returncode == 0
    if not ok:
        log.warning("compiling %s failed: %s", folder / f"{stem}.c", proc.stderr[-1000:])
    return {"compiled": ok, "compiler": gcc, "compile_s": round(time.perf_counter() - t0, 3),
            "compiler_error": "" if ok else proc.stderr[-2000:]}
