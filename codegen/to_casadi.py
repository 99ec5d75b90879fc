"""Translate sympy expressions into CasADi SX graphs, keeping shared subexpressions shared."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import casadi as ca
import sympy as sp

__all__ = ["sympy_to_sx"]

_FUNCS: dict[type, Callable[[ca.SX], ca.SX]] = {
    sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.exp: ca.exp, sp.log: ca.log,
    sp.Abs: ca.fabs, sp.sign: ca.sign, sp.sqrt: ca.sqrt,
}


def sympy_to_sx(exprs: Sequence[sp.Expr], symbols: Mapping[sp.Symbol, ca.SX]) -> list[ca.SX]:
    """Translate expressions to SX, mapping each sympy symbol to the given SX scalar.

    Identical subtrees (equal sympy nodes) become one SX node, so the graph CasADi sees is
    as shared as the sympy one.

    Parameters
    ----------
    exprs : sequence of sympy.Expr
        Expressions built from ``symbols``, numbers, ``+ * **`` and elementary functions.
    symbols : mapping
        sympy symbol -> scalar ``ca.SX`` that stands for it.

    Returns
    -------
    list of ca.SX
        One scalar SX per expression.

    Raises
    ------
    TypeError
        On a sympy node type with no CasADi counterpart (the message names it).
    """
    memo: dict[sp.Basic, ca.SX] = dict(symbols)

    def walk(node: sp.Basic) -> ca.SX:
        hit = memo.get(node)
        if hit is not None:
            return hit
        if node.is_Number:
            out = ca.SX(float(node))
        elif node.is_Add:
            args = [walk(a) for a in node.args]
            out = args[0]
            for a in args[1:]:
                out = out + a
        elif node.is_Mul:
            args = [walk(a) for a in node.args]
            out = args[0]
            for a in args[1:]:
                out = out * a
        elif node.is_Pow:
            base, expo = node.args
            b = walk(base)
            if expo == 2:
                out = b * b
            elif expo == -1:
                out = 1 / b
            elif expo.is_Integer:
                out = ca.constpow(b, int(expo))
            else:
                out = b ** walk(expo)
        elif type(node) in _FUNCS:
            out = _FUNCS[type(node)](walk(node.args[0]))
        elif node.is_Symbol:
            raise TypeError(f"symbol {node} has no SX counterpart in the mapping")
        else:
            raise TypeError(f"cannot translate sympy node {type(node).__name__}: {node}")
        memo[node] = out
        return out

    return [walk(sp.sympify(e)) for e in exprs]
