"""Energies stored in the kernel's state: kinetic (every inertia) and potential (the springs)."""
from __future__ import annotations

from numba import njit

from .kernel_layout import (JIT, P_JCO, P_JE, P_JFIX, P_JP1, P_JP2, P_K1, P_K3, P_MEFF, X_PHI1,
                            X_PHI2, X_PHI3, X_WCO1, X_WCO2, X_WD, X_WE, X_WP1, X_WP2, X_WW)


@njit(**JIT)
def _kinetic(x, p):
    jp1 = p[P_JP1]
    jp2 = p[P_JP2]
    return 0.5 * (p[P_JE] * x[X_WE] ** 2 + p[P_JCO] * (x[X_WCO1] ** 2 + x[X_WCO2] ** 2)
                  + jp1 * x[X_WP1] ** 2 + jp2 * x[X_WP2] ** 2 + p[P_JFIX] * x[X_WD] ** 2
                  + p[P_MEFF] * x[X_WW] ** 2)


@njit(**JIT)
def kinetic_energy(x, p):
    """Kinetic energy of every inertia [J]."""
    return _kinetic(x, p)


@njit(**JIT)
def spring_energy(x, p):
    """Potential energy in the three spring elements [J]."""
    return 0.5 * (p[P_K1] * (x[X_PHI1] ** 2 + x[X_PHI2] ** 2) + p[P_K3] * x[X_PHI3] ** 2)
