"""Dense QP building blocks of the SQP back end (layer 4): Hessian convexification and DAQP's
QPs (plain and elastic), on the NLP's dense derivatives (:meth:`ntgpy.nlp.NLP.jacobian_dense`).

See :mod:`ntgpy.solvers.sqp` for the method; DAQP is Arnström, Bemporad & Axehill, "A dual
active-set solver for embedded quadratic programming using recursive LDLᵀ updates", IEEE TAC
67(8), 2022.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["DAQP_EXIT", "convexify", "violations", "DaqpQP"]

_max = np.maximum.reduce  # ndarray.max without its Python wrapper

#: DAQP's exit flags (daqp's constants.h).
DAQP_EXIT = {1: "optimal", 2: "soft optimal", 4: "optimal (inexact)", -1: "infeasible",
             -2: "cycling", -3: "unbounded", -4: "iteration limit", -5: "non-convex",
             -6: "overdetermined initial active set", -7: "time limit"}


def convexify(H, Je, min_eigenvalue, allow_range_shift=True):
    """``(H', sigma, C, min_eig)``: H' = H if it factors, else the modification described in
    :mod:`ntgpy.solvers.sqp`. ``sigma`` > 0 for the range-space shift H + σ Y Yᵀ, whose QP has the
    same minimiser while the rows of ``Je`` stay active, and multipliers λ_E = λ'_E + σ C J_E d
    on them (C = (J_E J_Eᵀ)⁺); ``min_eig`` when eigenvalues were modified."""
    try:
        np.linalg.cholesky(H)
        return H, 0.0, None, None
    except np.linalg.LinAlgError:
        pass
    scale = max(1.0, float(np.max(np.abs(H))))
    if allow_range_shift and Je.shape[0]:
        U, sv, Vt = np.linalg.svd(Je)
        r = int(np.sum(sv > 1e-12 * sv[0])) if sv.size else 0
        Y, Z = Vt[:r].T, Vt[r:].T
        HZ = H @ Z
        try:
            L = np.linalg.cholesky(Z.T @ HZ)          # reduced Hessian positive definite
            B = np.linalg.solve(L, HZ.T @ Y)          # L⁻¹ Zᵀ H Y
            S = Y.T @ H @ Y - B.T @ B                 # Schur complement of ZᵀHZ
            sigma = 1.5 * max(0.0, -float(np.linalg.eigvalsh(S)[0])) + 1e-4 * scale
            Hs = H + sigma * (Y @ Y.T)
            np.linalg.cholesky(Hs)
            Ur = U[:, :r]
            return Hs, sigma, (Ur / sv[:r] ** 2) @ Ur.T, None
        except np.linalg.LinAlgError:
            pass
    w, V = np.linalg.eigh(H)
    wm = np.maximum(np.abs(w), min_eigenvalue * scale)
    return (V * wm) @ V.T, 0.0, None, float(w[0])


def violations(lo, up, r):
    """dist(r_i, [lo_i, up_i]) per row: the terms of the ℓ1 merit function."""
    return np.maximum(lo - r, 0.0) + np.maximum(r - up, 0.0)


class DaqpQP:
    """The QPs of one solve on DAQP: the rows with a finite bound, warm-started duals.

    :meth:`solve` hands DAQP only the rows that can matter (constraint generation, as
    active-set codes screen far-from-active constraints): the equality rows, the rows with a
    non-negligible warm-start multiplier and their neighbours (the same constraint at the
    adjacent points, where a time-shifted active set moves: on the chain's agents this spares
    half the first QPs a second DAQP call), the rows violated or active at ``d = 0``, and
    those the previous QP of the solve needed; the other rows are checked at the solution
    and, where one is violated, added and the QP re-solved (warm-started). The QP is strictly
    convex, so its minimiser is unique and the same as on every row (rows satisfied at a
    minimiser with zero multipliers leave its KKT conditions unchanged); DAQP's set-up
    (``A R⁻¹``, ``O(m n²)``), the bulk of its time on the paper's problems (366 rows, 27
    variables: 88 of 98 µs), shrinks with the rows. A failing screened QP is re-solved on
    every row, so failures are DAQP's own.
    """

    #: screened rounds before a QP is solved on every row
    max_rounds = 4

    def __init__(self, cl, cu, qp_iter_limit):
        try:
            import daqp
        except ImportError as exc:  # pragma: no cover - installation problem
            raise ImportError("solver='sqp' needs DAQP: `pip install daqp`") from exc
        self.daqp = daqp
        self.keep = keep = np.isfinite(cl)
        keep |= np.isfinite(cu)
        self.all_kept = bool(np.logical_and.reduce(keep))
        self.cl, self.cu = (cl, cu) if self.all_kept else (cl[keep], cu[keep])
        self.eq = self.cl == self.cu
        self.sense = self.eq.astype(np.int32)
        self.sense *= 5  # DAQP's sense: 5 equality, 0 inequality
        self.iter_limit = int(qp_iter_limit)
        self.rows = self.eq.copy()  # the rows the last screened QP needed
        self.iterations = 0
        self.solves = 0
        self.daqp_calls = 0
        self.seconds = 0.0

    def _daqp(self, H, grad, A, up, lo, sense, dual_start):
        t0 = time.perf_counter()
        d, _, flag, info = self.daqp.solve(H, grad, A, up, lo, sense, dual_start=dual_start,
                                           iter_limit=self.iter_limit, primal_tol=1e-10,
                                           eps_prox=0.0)
        self.seconds += time.perf_counter() - t0
        self.iterations += int(info["iterations"])
        self.daqp_calls += 1
        return d, info["lam"], int(flag)

    def solve(self, H, grad, J, g, dual_start):
        """The QP at (grad, J, g): ``(d, λ on the kept rows, DAQP exit flag)``."""
        A, gk = (J, g) if self.all_kept else (J[self.keep], g[self.keep])
        up, lo = self.cu - gk, self.cl - gk
        self.solves += 1
        # a warm start from an interior-point solve has every multiplier nonzero: only the
        # non-negligible ones mark rows
        big = np.abs(dual_start)
        big = big > 1e-6 * _max(big, initial=1.0)
        # and their neighbours: a row's neighbour is the same constraint at the next point
        # (rows are function-major, time-minor), where a shifted warm start's active
        # constraint tends to be now
        rows = self.rows | big
        rows |= up <= 0
        rows |= lo >= 0
        rows[1:] |= big[:-1]
        rows[:-1] |= big[1:]
        start, flag = dual_start, 1
        for _ in range(self.max_rounds):
            sub = rows.nonzero()[0]
            if 2 * sub.size >= rows.size:
                break
            d, ls, flag = self._daqp(H, grad, A[sub], up[sub], lo[sub], self.sense[sub],
                                     start[sub])
            if flag <= 0:
                break
            r = A @ d
            add = r > up
            add |= r < lo
            add[sub] = False  # the rows DAQP had
            lam = np.zeros(rows.size)
            lam[sub] = ls
            if not add.any():  # every other row holds: the minimiser of the whole QP
                self.rows = rows
                return d, lam, flag
            rows = rows | add
            start = lam
        self.rows = rows
        d, lam, flag = self._daqp(H, grad, np.ascontiguousarray(A), up, lo, self.sense,
                                  dual_start if flag <= 0 else start)
        return d, lam, flag

    def solve_elastic(self, H, grad, J, g, weight):
        """Elastic QP: min ½dᵀHd + ∇fᵀd + w Σt + ½εtᵀt s.t. lo − t ≤ Jd ≤ up + t, t ≥ 0.

        Variables are ordered (t, d) so that t ≥ 0 are DAQP's simple bounds; ε = 1e-8 w keeps
        the Hessian positive definite. Returns ``(d, λ, t, flag)``.
        """
        A = J[self.keep]
        gk = g[self.keep]
        lo, up = self.cl - gk, self.cu - gk
        mk, n = A.shape
        eps = 1e-8 * weight
        Hel = np.zeros((mk + n, mk + n))
        Hel[:mk, :mk] = eps * np.eye(mk)
        Hel[mk:, mk:] = H
        f = np.concatenate([np.full(mk, weight), grad])
        eye = np.eye(mk)
        Ael = np.ascontiguousarray(np.block([[eye, A], [-eye, A]]))
        inf = np.full(mk, np.inf)
        bl = np.concatenate([np.zeros(mk), lo, -inf])
        bu = np.concatenate([inf, inf, up])
        t0 = time.perf_counter()
        z, _, flag, info = self.daqp.solve(Hel, f, Ael, bu, bl, iter_limit=10 * self.iter_limit,
                                           primal_tol=1e-10, eps_prox=0.0)
        self.seconds += time.perf_counter() - t0
        self.iterations += int(info["iterations"])
        self.solves += 1
        self.daqp_calls += 1
        lam = np.asarray(info["lam"])
        return np.asarray(z[mk:]), lam[mk:2 * mk] + lam[2 * mk:], np.asarray(z[:mk]), int(flag)
