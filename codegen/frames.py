"""Frames of MODEL.md as sympy matrices: rotations o-b-a-m and the skew-symmetric operator."""

from __future__ import annotations

import sympy as sp

__all__ = ["rot_x", "rot_y", "rot_z", "skew", "R_ob", "R_ba", "R_am"]


def rot_x(t: sp.Expr) -> sp.Matrix:
    """Right-handed rotation about x by angle ``t`` [rad]: maps rotated-frame vectors back."""
    c, s = sp.cos(t), sp.sin(t)
    return sp.Matrix([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(t: sp.Expr) -> sp.Matrix:
    """Right-handed rotation about y by angle ``t`` [rad]."""
    c, s = sp.cos(t), sp.sin(t)
    return sp.Matrix([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(t: sp.Expr) -> sp.Matrix:
    """Right-handed rotation about z by angle ``t`` [rad]."""
    c, s = sp.cos(t), sp.sin(t)
    return sp.Matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def skew(v: sp.Matrix) -> sp.Matrix:
    """Cross-product matrix: ``skew(v) @ w == v x w``."""
    return sp.Matrix([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def R_ob(phi: sp.Expr, theta: sp.Expr, psi: sp.Expr) -> sp.Matrix:
    """Base attitude, Z-Y-X Euler angles: ``v_o = R_ob @ v_b`` (MODEL.md, frame b)."""
    return rot_z(psi) * rot_y(theta) * rot_x(phi)


def R_ba(psi_a: sp.Expr) -> sp.Matrix:
    """Azimuth joint: frame b turned by ``psi_a`` about z_b, ``v_b = R_ba @ v_a``."""
    return rot_z(psi_a)


def R_am(theta_m: sp.Expr) -> sp.Matrix:
    """Elevation joint: frame a turned by ``theta_m`` about y_a, ``v_a = R_am @ v_m``."""
    return rot_y(theta_m)
