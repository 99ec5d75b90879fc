"""Constant powers of a CasADi function as square roots (no ``pow`` in the generated C).

The ESO's and WSEF's fal (Eq. 5) raises ``|e|`` to the gains' exponents, fixed numbers such
as 0.5 or 0.75. ``pow`` costs an embedded target hundreds of cycles where ``sqrt`` is one
instruction (the Cortex-M4F's VSQRT), so an exponent that is a whole multiple of 1/4 is
rewritten as products of ``x``, ``sqrt(x)`` and ``sqrt(sqrt(x))``: the same function, equal
to rounding (both are correctly rounded to within a few units in the last place, and both
are NaN for ``x < 0``). Other exponents keep their ``pow``.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["without_constant_powers"]

#: Largest whole part of an exponent that is rewritten (x**3.75 at most).
_MAX_WHOLE = 3


def _quarter_power(x: ca.SX, exponent: float) -> ca.SX | None:
    """``x ** exponent`` by products of roots, or None when ``exponent`` is no quarter
    multiple in ``(0, _MAX_WHOLE + 1)``."""
    quarters = exponent * 4
    if not 0 < exponent < _MAX_WHOLE + 1 or quarters != round(quarters):
        return None
    whole, rest = divmod(int(round(quarters)), 4)
    factors = [x] * whole
    if rest & 2:
        factors.append(ca.sqrt(x))
    if rest & 1:
        factors.append(ca.sqrt(ca.sqrt(x)))
    out = factors[0]
    for f in factors[1:]:
        out = out * f
    return out


def without_constant_powers(f: ca.Function) -> ca.Function:
    """``f`` (an SX function) with its constant quarter-multiple powers as square roots,
    rebuilt instruction by instruction (names of inputs and outputs kept)."""
    sx_in = f.sx_in()
    outputs = [ca.SX.zeros(f.sparsity_out(j)) for j in range(f.n_out())]
    work: dict[int, ca.SX] = {}
    constant: dict[int, float] = {}
    for k in range(f.n_instructions()):
        op, arg, res = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_INPUT:
            work[res[0]] = sx_in[arg[0]].nz[arg[1]]
        elif op == ca.OP_OUTPUT:
            outputs[res[0]].nz[res[1]] = work[arg[0]]
            continue
        elif op == ca.OP_CONST:
            value = float(f.instruction_constant(k))
            work[res[0]] = ca.SX(value)
        elif op == ca.OP_CONSTPOW and arg[1] in constant and (
                root := _quarter_power(work[arg[0]], constant[arg[1]])) is not None:
            work[res[0]] = root
        elif len(arg) == 2:
            work[res[0]] = ca.SX.binary(op, work[arg[0]], work[arg[1]])
        elif len(arg) == 1:
            work[res[0]] = ca.SX.unary(op, work[arg[0]])
        else:
            raise ValueError(f"{f.name()}: instruction {k} (operation {op}) has {len(arg)} "
                             "inputs; only unary and binary operations are rebuilt")
        constant.pop(res[0], None)            # the work slot now holds something else
        if op == ca.OP_CONST:
            constant[res[0]] = value
    return ca.Function(f.name(), sx_in, outputs, f.name_in(), f.name_out(), {"cse": True})
