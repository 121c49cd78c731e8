"""MINPACK's Levenberg-Marquardt (``lmder``) with the linear algebra on the normal equations.

The tracker's fits (:mod:`capture.tracking`) have 1,500-1,800 residuals over 69 unknowns,
and each residual depends on at most two joints. MINPACK (what
``scipy.optimize.least_squares(method="lm")`` runs) factors the dense Jacobian by
Householder QR at every iteration, about half of a fit's time. Every quantity its
iteration uses is a function of ``J^T J``, ``J^T f`` and the column norms of ``J`` alone:
the Gauss-Newton and damped steps, the bounds of More's search for the damping parameter
and its Newton correction, the predicted reduction and the scaled gradient. So this is the
same algorithm, step for step (Moré, "The Levenberg-Marquardt algorithm: implementation and
theory", 1978, and MINPACK-1's ``lmder`` and ``lmpar``), its inputs the normal equations,
which the caller forms without the dense Jacobian; the damped systems are solved by
Cholesky factors of ``n x n`` matrices. In exact arithmetic the iterates are MINPACK's;
in floating point they agree to rounding (tests/test_levenberg_marquardt.py). Two earlier
normal-equation solvers with their own damping rules tracked worse (benchmarks/README.md,
sessions 14 and 21): the rules, not the linear algebra, made the difference.

Pure compute: callables in, arrays out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

_EPS = float(np.finfo(float).eps)
_DWARF = float(np.finfo(float).tiny)


@dataclass
class LeastSquaresResult:
    """Where :func:`levenberg_marquardt` stopped.

    Attributes
    ----------
    x : ndarray (n,)
        The last accepted point.
    fun : ndarray (m,)
        The residuals there.
    evaluations : int
        Residual evaluations, the first included (MINPACK's ``nfev``).
    status : int
        MINPACK's ``info``: 1-3 converged (reduction, step, both), 4 gradient, 5 evaluations
        exhausted, 6-8 tolerances too small to improve.
    """

    x: np.ndarray
    fun: np.ndarray
    evaluations: int
    status: int


class _DampedSystem:
    """``(J^T J + par D^2) x = J^T f`` for any ``par``, by Cholesky factors of the scaled normal
    matrix ``D^-1 J^T J D^-1 + par I`` (MINPACK's ``qrsolv`` finds, by Givens rotations of the
    Jacobian's R, a triangle ``S`` with ``S^T S`` this matrix scaled by D and permuted).
    Solutions are returned as ``y = D x``, what MINPACK's norms are of."""

    def __init__(self, normal: np.ndarray, gradient: np.ndarray, diag: np.ndarray):
        self.scale = 1.0 / diag
        self.matrix = normal * self.scale[:, None] * self.scale[None, :]
        self.rhs = gradient * self.scale
        self.identity = np.eye(len(diag))

    def solve(self, par: float) -> tuple[np.ndarray, float | None]:
        """``y`` at ``par`` and ``|S^-T y|^2``; None for it where ``J^T J`` is singular at
        ``par`` 0, ``y`` then the least-squares solution of least norm (MINPACK's, for a
        rank-deficient Jacobian, is a least-squares one too)."""
        from scipy.linalg.lapack import dpotrf, dpotrs, dtrtrs

        # LAPACK directly: scipy.linalg's wrappers cost more than a 69 x 69 factor does.
        factor, info = dpotrf(self.matrix + par * self.identity if par else self.matrix, lower=1, clean=0)
        if info != 0:
            # Singular, or not quite positive by rounding: through the eigenvalues instead.
            eigenvalues, vectors = np.linalg.eigh(self.matrix)
            eigenvalues = np.maximum(eigenvalues, 0.0) + par
            # Damped, every eigenvalue is at least par; undamped, those at rounding's level are nil.
            kept = eigenvalues > (0.0 if par else len(eigenvalues) * _EPS * eigenvalues.max())
            c = np.where(kept, vectors.T @ self.rhs, 0.0) / np.where(kept, eigenvalues, 1.0)
            return vectors @ c, (float(np.sum(c * c / np.where(kept, eigenvalues, 1.0))) if kept.all() else None)
        y = dpotrs(factor, self.rhs, lower=1)[0]
        w = dtrtrs(factor, y, lower=1)[0]
        return y, float(w @ w)

    def solution(self, y: np.ndarray) -> np.ndarray:
        return self.scale * y


def _damping(system: _DampedSystem, gradient_norm: float, delta: float, par: float) -> tuple[float, np.ndarray]:
    """MINPACK's ``lmpar``: the damping ``par`` whose step ``x`` has ``|D x|`` within a tenth
    of ``delta`` (or the Gauss-Newton step where that is shorter), and that step."""
    y, w = system.solve(0.0)
    dxnorm = float(np.linalg.norm(y))
    fp = dxnorm - delta
    if fp <= 0.1 * delta:
        return 0.0, system.solution(y)
    parl = 0.0
    if w is not None:
        # |R^-T P^T D (D x) / |D x||^2, the lower bound's denominator.
        parl = (fp / delta) / (w / dxnorm**2)
    paru = gradient_norm / delta
    if paru == 0.0:
        paru = _DWARF / min(delta, 0.1)
    par = min(max(par, parl), paru)
    if par == 0.0:
        par = gradient_norm / dxnorm
    iteration = 0
    while True:
        iteration += 1
        if par == 0.0:
            par = max(_DWARF, 0.001 * paru)
        y, w = system.solve(par)
        dxnorm = float(np.linalg.norm(y))
        previous, fp = fp, dxnorm - delta
        if abs(fp) <= 0.1 * delta or (parl == 0.0 and fp <= previous < 0.0) or iteration == 10:
            return par, system.solution(y)
        # The Newton correction: |S^-T P^T D (D x) / |D x||^2 with S^T S = P^T (J^T J + par D^2) P.
        correction = (fp / delta) / (w / dxnorm**2)
        if fp > 0.0:
            parl = max(parl, par)
        elif fp < 0.0:
            paru = min(paru, par)
        par = max(parl, par + correction)


def levenberg_marquardt(fun: Callable[[np.ndarray], np.ndarray],
                        normal_equations: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
                        x0: np.ndarray, diag: np.ndarray | float, max_evaluations: int,
                        ftol: float = 1e-8, xtol: float = 1e-8, gtol: float = 1e-8,
                        factor: float = 100.0) -> LeastSquaresResult:
    """Minimise ``|fun(x)|^2`` by MINPACK's ``lmder`` (mode 2: a fixed scaling ``diag``).

    Parameters
    ----------
    fun : callable
        ``fun(x)`` (n,) -> residuals (m,).
    normal_equations : callable
        ``normal_equations(x)`` -> (``J^T J`` (n, n), ``J^T f`` (n,)) at ``x``, ``J`` the
        Jacobian of ``fun`` (m, n) and ``f = fun(x)``. It is asked for at accepted points only.
    x0 : ndarray (n,)
    diag : ndarray (n,) or float
        The variables' scaling, positive: ``scipy.optimize.least_squares``'s ``1 / x_scale``.
    max_evaluations : int
        Residual evaluations allowed, the first included (``max_nfev``).
    ftol, xtol, gtol, factor : float
        MINPACK's tolerances on the relative reduction, the step and the gradient's cosine,
        and the initial step bound as a multiple of ``|D x0|`` (scipy's values).
    """
    x = np.array(x0, dtype=np.float64).ravel()
    n = len(x)
    diag = np.broadcast_to(np.asarray(diag, dtype=np.float64), (n,)).copy()
    if np.any(diag <= 0.0):
        raise ValueError("diag must be positive")
    if max_evaluations < 1:
        raise ValueError("max_evaluations must be at least 1")
    f = np.asarray(fun(x), dtype=np.float64)
    evaluations = 1
    fnorm = float(np.linalg.norm(f))
    par, delta, xnorm = 0.0, 0.0, 0.0
    accepted = 1
    while True:
        normal, gradient = normal_equations(x)
        column_norms = np.sqrt(np.maximum(np.diag(normal), 0.0))
        if accepted == 1:
            xnorm = float(np.linalg.norm(diag * x))
            delta = factor * xnorm if xnorm else factor
        gnorm = 0.0
        if fnorm:
            seen = column_norms > 0.0
            gnorm = float(np.max(np.abs(gradient[seen]) / column_norms[seen]) / fnorm) if seen.any() else 0.0
        if gnorm <= gtol:
            return LeastSquaresResult(x, f, evaluations, 4)
        system = _DampedSystem(normal, gradient, diag)
        gradient_norm = float(np.linalg.norm(gradient / diag))
        while True:
            par, step = _damping(system, gradient_norm, delta, par)
            step = -step
            trial = x + step
            pnorm = float(np.linalg.norm(diag * step))
            if accepted == 1:
                delta = min(delta, pnorm)
            f_trial = np.asarray(fun(trial), dtype=np.float64)
            evaluations += 1
            fnorm1 = float(np.linalg.norm(f_trial))
            actred = 1.0 - (fnorm1 / fnorm) ** 2 if 0.1 * fnorm1 < fnorm else -1.0
            # |J p|^2 from the normal equations: p^T J^T J p.
            temp1 = np.sqrt(max(float(step @ normal @ step), 0.0)) / fnorm
            temp2 = np.sqrt(par) * pnorm / fnorm
            prered = temp1**2 + temp2**2 / 0.5
            dirder = -(temp1**2 + temp2**2)
            ratio = actred / prered if prered != 0.0 else 0.0
            delta, par = _new_bound(ratio, actred, dirder, fnorm1 / fnorm, delta, pnorm, par)
            if ratio >= 1e-4:
                x, f, fnorm = trial, f_trial, fnorm1
                xnorm = float(np.linalg.norm(diag * x))
                accepted += 1
            status = (_converged(actred, prered, ratio, delta, xnorm, ftol, xtol)
                      or _stuck(actred, prered, ratio, delta, xnorm, gnorm, evaluations >= max_evaluations))
            if status:
                return LeastSquaresResult(x, f, evaluations, status)
            if ratio >= 1e-4:
                break


def _new_bound(ratio: float, actred: float, dirder: float, reduction: float, delta: float, pnorm: float,
               par: float) -> tuple[float, float]:
    """``lmder``'s update of the step bound ``delta`` and the damping ``par`` from the ratio of
    the actual to the predicted reduction (``reduction``: the new residual norm over the old)."""
    if ratio <= 0.25:
        temp = 0.5 if actred >= 0.0 else 0.5 * dirder / (dirder + 0.5 * actred)
        if 0.1 * reduction >= 1.0 or temp < 0.1:
            temp = 0.1
        return temp * min(delta, pnorm / 0.1), par / temp
    if par == 0.0 or ratio >= 0.75:
        return pnorm / 0.5, 0.5 * par
    return delta, par


def _converged(actred: float, prered: float, ratio: float, delta: float, xnorm: float, ftol: float,
               xtol: float) -> int:
    """``lmder``'s convergence tests (its ``info`` 1-3; 0 to go on)."""
    converged = abs(actred) <= ftol and prered <= ftol and 0.5 * ratio <= 1.0
    small_step = delta <= xtol * xnorm
    if converged or small_step:
        return 3 if converged and small_step else 1 if converged else 2
    return 0


def _stuck(actred: float, prered: float, ratio: float, delta: float, xnorm: float, gnorm: float,
           exhausted: bool) -> int:
    """``lmder``'s tests for the evaluations exhausted and for tolerances too small to improve
    (``info`` 5-8, the last that holds, as ``lmder`` sets them in turn; 0 to go on)."""
    status = 5 if exhausted else 0
    if abs(actred) <= _EPS and prered <= _EPS and 0.5 * ratio <= 1.0:
        status = 6
    if delta <= _EPS * xnorm:
        status = 7
    if gnorm <= _EPS:
        status = 8
    return status
