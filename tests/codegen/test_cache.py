"""The model cache: hit, rebuild after truncation or a broken manifest, key changes."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from codegen import build_model, cache, load_params
from codegen.model import DERIVATION_SOURCES


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GIMBAL_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _probe(model) -> np.ndarray:
    return model.forward([0.3, -0.1], [1.0, 2.0], [0.01, -0.02], np.linspace(-1, 1, 12),
                         load_params("paper"))[0]


def test_rebuilds_truncated_and_unlisted_entries(fresh_cache, caplog) -> None:
    first = build_model()
    assert first.info["built_now"]
    reference = _probe(first)
    folder = fresh_cache / "codegen" / first.info["digest"]
    assert folder.is_dir() and (folder / "manifest.json").is_file()
    assert build_model().info["built_now"] is False        # valid entry: a hit

    target = folder / "forward.casadi"
    target.write_bytes(target.read_bytes()[:100])           # truncated artifact
    with caplog.at_level(logging.WARNING, logger="codegen.cache"):
        again = build_model()
    assert again.info["built_now"]
    assert "does not match its manifest" in caplog.text
    np.testing.assert_array_equal(_probe(again), reference)

    (folder / "manifest.json").write_text("{not json")       # interrupted write
    assert build_model().info["built_now"]
    (folder / "manifest.json").unlink()                     # no manifest at all
    assert build_model().info["built_now"]
    manifest = json.loads((folder / "manifest.json").read_text())
    assert set(manifest["files"]) >= {"forward.casadi", "gimbal_model.c", "gimbal_model.so"}


def test_key_depends_on_sources_and_options(tmp_path) -> None:
    base = cache.source_digest(DERIVATION_SOURCES, {"cflags": ["-O2"]})
    assert cache.source_digest(DERIVATION_SOURCES, {"cflags": ["-O2"]}) == base
    assert cache.source_digest(DERIVATION_SOURCES, {"cflags": ["-O3"]}) != base
    copy = tmp_path / "eom.py"
    copy.write_text(DERIVATION_SOURCES[1].read_text() + "\n# edited\n")
    edited = [copy if p.name == "eom.py" else p for p in DERIVATION_SOURCES]
    assert cache.source_digest(edited, {"cflags": ["-O2"]}) != cache.source_digest(
        [p for p in DERIVATION_SOURCES], {"cflags": ["-O2"]})


def test_cache_root_from_environment(fresh_cache) -> None:
    assert cache.cache_root() == fresh_cache.resolve()


def test_without_compiler_falls_back_to_serialized(fresh_cache, monkeypatch) -> None:
    import codegen.cache as cache_module
    from codegen import CompilerMissingWarning

    monkeypatch.setattr(cache_module.shutil, "which", lambda name: None)
    with pytest.warns(CompilerMissingWarning, match="serialized"):
        model = build_model()
    assert model.backend == "serialized"
    assert model.info["compiled"] is False
    reference = build_model("memory")
    np.testing.assert_allclose(_probe(model), _probe(reference), rtol=1e-12, atol=1e-12)
    with pytest.raises(RuntimeError, match="no compiled model"):
        build_model("compiled")


_RACER = r"""
import hashlib, os, sys, time
from pathlib import Path
from codegen import cache

start, worker, force = float(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
while time.time() < start:                  # all workers leave this line together
    pass

def build(folder: Path) -> dict:
    # every build writes the same artifact in pieces, slower for later workers, so that
    # some finish while others are still building, and they replace the entry in turn
    with open(folder / "data.bin", "wb") as fh:
        for k in range(20):
            for _ in range(2000 * worker):
                hashlib.sha256(b"busy")
            fh.write(hashlib.sha256(str(k).encode()).digest() * 4096)
    return {"worker": worker}

entry, built = cache.load_or_build("race", build, force=force, kind="race")
expected = entry.manifest["files"]["data.bin"]
for _ in range(300):                        # load it as a user would, again and again
    if hashlib.sha256(entry.path("data.bin").read_bytes()).hexdigest() != expected:
        raise SystemExit("data.bin changed under a reader")
print("built" if built else "loaded")
"""


@pytest.mark.parametrize("force", [False, True])
def test_concurrent_first_builds_never_break_a_reader(tmp_path, force) -> None:
    # Several processes at once on an empty cache (and, forced, each rebuilding the entry
    # the others are reading): every one gets a complete, verified entry it can read while
    # the others finish, and (not forced) exactly one of them builds it.
    import os
    import subprocess
    import sys
    import time

    repo = Path(__file__).resolve().parents[2]
    for attempt in range(3):
        env = {**os.environ, "GIMBAL_CACHE_DIR": str(tmp_path / f"cache{attempt}")}
        start = time.time() + 2.0
        procs = [subprocess.Popen([sys.executable, "-c", _RACER, repr(start), str(w),
                                   "1" if force else "0"], cwd=repo, env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for w in range(4)]
        outcomes = [p.communicate(timeout=120) for p in procs]
        for p, (_, err) in zip(procs, outcomes, strict=True):
            assert p.returncode == 0, err
        said = sorted(out.strip() for out, _ in outcomes)
        assert said == (["built"] * 4 if force else ["built"] + ["loaded"] * 3)
        leftovers = [p.name for p in (tmp_path / f"cache{attempt}" / "race").iterdir()
                     if p.name != "race" and not p.name.endswith(".lock")]
        assert leftovers == []                  # no temporary build folder left behind
