"""Forward-dynamics speed: CasADi in memory, compiled C and serialized, vs naive sympy.lambdify.

Run ``python benchmarks/model_speed.py``. Every variant evaluates the same equations (Eq. 1)
on the same states in this one run through ``GimbalModel.forward`` (the public interface); the
script checks that they agree, then prints the time per single call [us] (mostly Python call
overhead), per state in a batch of 10,000 [ns] (the compiled backend runs a C loop over the
states) and the ratios to the naive baseline, which lambdifies F, R, D, G with numpy and solves
the 12x12 system with ``numpy.linalg.solve``.
"""

from __future__ import annotations

import argparse

import numpy as np
import sympy as sp
from timing import best_of

from codegen import build_model, derive_eom, load_params


def naive_lambdify():
    """Forward dynamics the straightforward way: lambdified matrices + a dense solve."""
    eom = derive_eom()
    args = [*eom.q, *eom.qd, *eom.base, *eom.p]
    mats = sp.lambdify(args, [eom.F, eom.R, eom.D, eom.G], "numpy")

    def single(q, qd, tau, base, p):
        F, R, D, G = (np.asarray(m, dtype=float) for m in mats(*q, *qd, *base, *p))
        x = np.linalg.solve(np.hstack([F, R]), D.ravel() + G @ tau)
        return x[:2]

    entries = sp.lambdify(args, [e for m in (eom.F, eom.R, eom.D, eom.G) for e in m], "numpy")

    def batch(q, qd, tau, base, p):
        n = q.shape[0]
        cols = [q[:, 0], q[:, 1], qd[:, 0], qd[:, 1], *base.T, *[np.full(n, v) for v in p]]
        flat = np.stack([np.broadcast_to(e, (n,)) for e in entries(*cols)], axis=1)
        F = flat[:, :24].reshape(n, 12, 2)
        R = flat[:, 24:144].reshape(n, 12, 10)
        D = flat[:, 144:156]
        G = flat[:, 156:].reshape(n, 12, 2)
        b = D + np.einsum("nij,nj->ni", G, tau)
        return np.linalg.solve(np.concatenate([F, R], axis=2), b[..., None])[:, :2, 0]

    return single, batch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=10_000, help="states per batched call")
    parser.add_argument("--calls", type=int, default=2000, help="single calls per timing")
    args = parser.parse_args()
    params = load_params("paper")
    p = params.to_vector()
    rng = np.random.default_rng(0)
    n = args.batch
    q = rng.uniform(-0.5, 0.5, (n, 2))
    qd = rng.uniform(-2, 2, (n, 2))
    tau = rng.uniform(-0.2, 0.2, (n, 2))
    base = rng.uniform(-0.5, 0.5, (n, 12))

    variants = {
        "casadi in memory (SX)": build_model("memory"),
        "casadi serialized": build_model("serialized"),
        "casadi compiled C": build_model("compiled"),
    }
    single_naive, batch_naive = naive_lambdify()
    ref = variants["casadi compiled C"].forward(q, qd, tau, base, p)[0]
    assert np.allclose(batch_naive(q[:50], qd[:50], tau[:50], base[:50], p), ref[:50],
                       rtol=1e-9, atol=1e-9)

    rows = []
    calls = args.calls
    t_single_naive = best_of(lambda: [single_naive(q[k], qd[k], tau[k], base[k], p)
                                      for k in range(calls // 4)], 3) / (calls // 4)
    t_batch_naive = best_of(lambda: batch_naive(q, qd, tau, base, p), 3) / n
    for name, model in variants.items():
        assert np.allclose(model.forward(q, qd, tau, base, p)[0], ref, rtol=1e-12, atol=1e-12)
        t_single = best_of(lambda model=model: [model.forward(q[k], qd[k], tau[k], base[k], p)
                                                for k in range(calls)], 3) / calls
        t_batch = best_of(lambda model=model: model.forward(q, qd, tau, base, p), 3) / n
        rows.append((name, t_single, t_batch))
    rows.append(("naive sympy.lambdify + numpy", t_single_naive, t_batch_naive))

    print(f"forward dynamics (qdd and 10 reactions), paper table, batch of {n} states")
    print(f"{'variant':32s} {'us/call':>10s} {'ns/state':>10s} {'x naive (call)':>15s} "
          f"{'x naive (batch)':>16s}")
    for name, ts, tb in rows:
        print(f"{name:32s} {ts * 1e6:10.1f} {tb * 1e9:10.0f} {t_single_naive / ts:15.1f} "
              f"{t_batch_naive / tb:16.1f}")


if __name__ == "__main__":
    main()
