"""Mutation check: does the test suite catch realistic single-point mistakes?

Each mutation file (TOML, ``tools/mutations/*.toml``) lists mutations::

    [[mutation]]
    file = "adaptive/nn/online.py"       # relative to the repository
    old = "(1.0 - self.margin)"          # text that occurs exactly once in the file
    new = "(1.0 + self.margin)"          # what a plausible mistake writes instead
    tests = ["tests/adaptive/test_nn_online.py"]   # pytest ids that should catch it
    why = "a worse update accepted"

For every mutation the working tree is copied to a temporary folder (without ``.git``,
caches and run outputs), the one edit is applied there, and the named tests run in that
copy (``python -m pytest -x -q``, the copy first on ``sys.path``): a failing test run
kills the mutation. The repository itself is never modified, so this can run beside other
work. Prints one line per mutation and the kill rate; exits 1 if any mutation is malformed
(its ``old`` text missing or ambiguous) and 2 if the rate is below ``--min-rate``.

Usage::

    python tools/mutation_check.py tools/mutations/*.toml [--only TEXT] [--min-rate 0.9]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_SKIP = shutil.ignore_patterns(".git", ".cache", "runs", "__pycache__", "*.egg-info",
                               ".mypy_cache", ".ruff_cache", ".pytest_cache", "build")


@dataclass(frozen=True)
class Mutation:
    source: str
    file: str
    old: str
    new: str
    tests: tuple[str, ...]
    why: str

    @property
    def label(self) -> str:
        return f"{self.file}: {self.why}"


def load(paths: list[Path]) -> list[Mutation]:
    out = []
    for path in paths:
        raw = tomllib.loads(path.read_text())
        for i, m in enumerate(raw.get("mutation", [])):
            missing = {"file", "old", "new", "tests", "why"} - set(m)
            if missing:
                raise SystemExit(f"{path}: mutation {i}: missing {sorted(missing)}")
            out.append(Mutation(path.name, m["file"], m["old"], m["new"],
                                tuple(m["tests"]), m["why"]))
    return out


def check_applicable(m: Mutation) -> str | None:
    text = (REPO / m.file).read_text()
    count = text.count(m.old)
    if count != 1:
        return f"'old' occurs {count} times in {m.file} (must be exactly once)"
    return None


def run_one(m: Mutation, workdir: Path, timeout: float) -> tuple[bool, float, str]:
    tree = workdir / "tree"
    if tree.exists():
        shutil.rmtree(tree)
    shutil.copytree(REPO, tree, ignore=_SKIP, symlinks=True)
    target = tree / m.file
    target.write_text(target.read_text().replace(m.old, m.new, 1))
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")
    env.setdefault("MPLBACKEND", "Agg")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
             "-W", "ignore::pytest.PytestUnraisableExceptionWarning", *m.tests],
            cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return True, time.perf_counter() - t0, "timeout (counted as killed)"
    tail = (proc.stdout.strip().splitlines() or [""])[-1]
    # Exit 1: a test failed (killed). 0: all passed (survived). Anything else (collection
    # error, usage error) would be a broken mutation check, not a kill: report it.
    if proc.returncode not in (0, 1):
        return False, time.perf_counter() - t0, f"pytest exit {proc.returncode}: {tail}"
    return proc.returncode == 1, time.perf_counter() - t0, tail


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="+", type=Path)
    ap.add_argument("--only", help="run the mutations whose file or reason contains this text")
    ap.add_argument("--min-rate", type=float, default=0.0)
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per mutation")
    args = ap.parse_args(argv)
    mutations = load(args.files)
    if args.only:
        mutations = [m for m in mutations if args.only in m.label]
    bad = [(m, err) for m in mutations if (err := check_applicable(m))]
    for m, err in bad:
        print(f"MALFORMED  {m.label}: {err}")
    if bad:
        return 1
    killed = 0
    with tempfile.TemporaryDirectory(prefix="gimbal-mutation-") as tmp:
        for i, m in enumerate(mutations, 1):
            dead, seconds, tail = run_one(m, Path(tmp), args.timeout)
            killed += dead
            word = "killed  " if dead else "SURVIVED"
            print(f"{i:3d}/{len(mutations)} {word} {seconds:6.1f} s  {m.label}  [{tail}]",
                  flush=True)
    rate = killed / max(len(mutations), 1)
    print(f"killed {killed} of {len(mutations)} mutations: {100 * rate:.1f} %")
    return 2 if rate < args.min_rate else 0


if __name__ == "__main__":
    raise SystemExit(main())
