"""The ``gimbal`` command: regenerate the model, run scenarios, fit disturbances.

The CLI is the only place that writes result files; it uses the Agg backend for plots.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["main"]

log = logging.getLogger("gimbal")


def _regenerate(args: argparse.Namespace) -> int:
    from codegen import build_model, load_params

    params = load_params(args.table)
    model = build_model(force=args.force)
    info = model.info
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    folder = Path(info["folder"])
    shutil.copy2(folder / "eq1_matrices.md", out / "eq1_matrices.md")
    zero2, rest = np.zeros(2), np.zeros(12)
    M, _ = model.mass_bias(zero2, zero2, rest, params)
    tilted = np.array([0.3, -0.2, 1.0, *np.zeros(9)])
    angles = np.deg2rad([[a, e] for a in (-45, 0, 30) for e in (-20, 0, 15)])
    grav = np.abs(model.inverse(angles, np.zeros_like(angles), np.zeros_like(angles), tilted,
                                params)[0]).max()
    summary = {
        "table": params.source,
        "cache_entry": str(folder),
        "built_now": info["built_now"],
        "backend": model.backend,
        "derivation_s": info["derivation_s"],
        "casadi_build_s": info["casadi_build_s"],
        "compile_s": info["compile_s"],
        "sympy_ops": info["sympy_ops"],
        "casadi_instructions": info["casadi_instructions"],
        "mass_matrix_at_zero_kg_m2": M.tolist(),
        "max_gravity_torque_tilted_base_Nm": float(grav),
        "matrices_markdown": str(out / "eq1_matrices.md"),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    state = "built now" if info["built_now"] else "cache hit (valid, up to date)"
    print(f"Gimbal model, Eq. 1 ({state})")
    print(f"  table           : {params.source}")
    print(f"  cache entry     : {folder}")
    print(f"  backend         : {model.backend}")
    print(f"  derivation      : {info['derivation_s']:.3f} s sympy, "
          f"{info['casadi_build_s']:.3f} s CasADi, {info['compile_s']:.2f} s gcc")
    ops = info["sympy_ops"]
    print("  sympy ops       : " + ", ".join(f"{k}_hat {v}" for k, v in ops.items()))
    print("  CasADi instr.   : " + ", ".join(
        f"{k} {v}" for k, v in info["casadi_instructions"].items()))
    print(f"  M(q=0) [kg m^2] : {np.array2string(M, precision=6)}")
    print(f"  gravity torque, tilted base, 9 poses: max {grav:.2e} N m (balanced geometry)")
    print(f"  wrote           : {out / 'eq1_matrices.md'}, {out / 'summary.json'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of the ``gimbal`` command (one sub-command per job)."""
    parser = argparse.ArgumentParser(prog="gimbal", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", required=True)
    regen = sub.add_parser("regenerate", help="derive Eq. 1, generate and compile the model")
    regen.add_argument("--table", default="paper", help="parameter table (name or .toml path)")
    regen.add_argument("--force", action="store_true", help="rebuild even if the cache is valid")
    regen.add_argument("--out", default="runs/model", help="folder for the readable matrices")
    regen.set_defaults(func=_regenerate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gimbal`` console command."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError) as exc:
        print(f"gimbal {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
