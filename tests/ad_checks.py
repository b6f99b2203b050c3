"""Shared check of CasADi AD against central finite differences, used by several test files."""

from __future__ import annotations

import casadi as ca
import numpy as np


def directions(shape: tuple[int, int], symmetric: bool) -> list[np.ndarray]:
    """Perturbation directions of a matrix input: unit entries, or E_ij + E_ji for symmetric inputs."""
    rows, cols = shape
    out = []
    for j in range(cols):
        for i in range(rows):
            if symmetric and i < j:
                continue
            E = np.zeros(shape)
            E[i, j] = 1.0
            if symmetric:
                E[j, i] = 1.0
            out.append(E)
    return out


def check_ad_against_fd(
    f: ca.Function, values: dict[str, np.ndarray], symmetric: set[str], *, h: float, tol: float
) -> None:
    """Every output of ``f`` differentiated by AD w.r.t. every input, against central differences.

    Each input is perturbed along every direction of :func:`directions` (symmetric perturbations for the
    inputs named in ``symmetric``) with step ``h``; the difference quotient must agree with the AD
    directional derivative within ``tol * max(1, |derivative|)`` entrywise.
    """
    syms = {name: ca.MX.sym(name, *f.size_in(name)) for name in f.name_in()}
    outs = f.call(syms)
    pairs = [(o, i) for o in f.name_out() for i in f.name_in()]
    jac = ca.Function("ad_jacobians", list(syms.values()), [ca.jacobian(outs[o], syms[i]) for o, i in pairs])
    J = jac(*[values[name] for name in f.name_in()])
    J = dict(zip(pairs, (np.array(j) for j in (J if isinstance(J, tuple) else (J,)))))
    for i in f.name_in():
        for E in directions(f.size_in(i), i in symmetric):
            plus, minus = dict(values), dict(values)
            plus[i] = values[i] + h * E
            minus[i] = values[i] - h * E
            fp, fm = f.call(plus), f.call(minus)
            for o in f.name_out():
                fd = (np.array(fp[o]) - np.array(fm[o])).ravel(order="F") / (2 * h)
                ad = J[(o, i)] @ E.ravel(order="F")
                assert np.all(np.abs(fd - ad) <= tol * np.maximum(1.0, np.abs(ad))), (o, i, E, fd, ad)
