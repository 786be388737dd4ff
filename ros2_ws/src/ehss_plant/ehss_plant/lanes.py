"""Lane-parallel plant integration (pure, numba): many plants advance one interval together.

``advance_lanes`` integrates L plants ("lanes") over the same interval [t, t + duration], each with its
own command, random-disturbance sample and carried step, with the scalar kernel's scheme and arithmetic
(``ehss_plant.model._advance``): the same Dormand-Prince stage functions (``_in2`` .. ``_err_norm``), the
same right-hand side (``_f`` with the kernel-constants tuple) and the same step bookkeeping (``_plan``,
``_settle``), so every lane ends bit for bit where the scalar kernel would (no fast-math, no fused
multiply-add contraction: the compiler may not reorder a lane's arithmetic). Only the order of the work
differs:

- the attempts run in rounds; in a round each stage is computed for all lanes still working before the
  next stage starts (stage-major). The stage loops run over contiguous columns of one workspace array,
  branch-free where it matters (selects, ``ktanh``), with every parameter a loop invariant (the constants
  tuple). For a plain plant (``model.plain_plant``: no spool lag, no temperature profile, no sine
  disturbance) they call ``model._f_plain_i``, which has no library call, and the compiler turns them
  into SIMD code (4 lanes per AVX2 instruction); otherwise they call ``_f`` (its exp/sin calls keep them
  scalar), and lanes being independent, the CPU still overlaps one lane's latencies with the others';
- the working lanes are kept in a dense prefix of the workspace's columns: a lane that reaches the end of
  the interval writes its result out and the last working lane moves into its column, so finished lanes
  cost nothing in the rounds that follow.

State layout is structure-of-arrays: ``X`` is (4, L) (rows x1 Pa, x2 m/s, x3 m, x4 A), updated in place.
"""
from __future__ import annotations

import numba
import numpy as np

from .model import (
    _C2,
    _C3,
    _C4,
    _C5,
    P_MAXSUB,
    P_TAU_V,
    P_TOL,
    _current,
    _current_reversal,
    _err5,
    _err_norm,
    _f,
    _f_plain_i,
    _first_step,
    _in2,
    _in3,
    _in4,
    _in5,
    _in6,
    _plan,
    _rhs_consts,
    _settle,
    _sol5,
    limit_current,
    plain_plant,
)

__all__ = ['advance_lanes', 'workspace', 'N_ROWS']

# rows of the workspace, one column per working lane
(_Y1, _Y2, _Y3, _K11, _K12, _K13, _K21, _K22, _K23, _K31, _K32, _K33, _K41, _K42, _K43, _K51, _K52, _K53,
 _K61, _K62, _K63, _Z1, _Z2, _Z3, _K71, _K72, _K73, _TR, _H, _SEG, _HC, _WANT, _ERR, _I0, _UL, _DR, _LAST,
 _BUDGET, _ATT, _REJ, _FRC, _ID) = range(42)
N_ROWS = 42


@numba.njit(cache=True, error_model='numpy')
def workspace(lanes: int) -> np.ndarray:
    """Scratch memory of ``advance_lanes`` for ``lanes`` lanes: (N_ROWS, lanes) float64."""
    return np.empty((N_ROWS, lanes))


def _stage_loops(_f):
    """The stage loops with stage function ``_f`` (``model._f``, or ``model._f_plain_i`` for a plain
    plant: called inline, so the loops are branch-free SIMD code)."""

    def stages(W: np.ndarray, n: int, t: float, c) -> None:
        """Stages 2..7 and the error norm of the attempt of columns 0..n-1 (one loop per stage over the lanes:
        ``model._dp5_step``'s expressions, column by column)."""
        for q in range(n):
            h = W[_H, q]
            W[_K21, q], W[_K22, q], W[_K23, q] = _f(
                t, W[_TR, q] + _C2 * h, _in2(h, W[_Y1, q], W[_K11, q]), _in2(h, W[_Y2, q], W[_K12, q]),
                _in2(h, W[_Y3, q], W[_K13, q]), W[_I0, q], W[_UL, q], c, W[_DR, q])
        for q in range(n):
            h = W[_H, q]
            W[_K31, q], W[_K32, q], W[_K33, q] = _f(
                t, W[_TR, q] + _C3 * h, _in3(h, W[_Y1, q], W[_K11, q], W[_K21, q]),
                _in3(h, W[_Y2, q], W[_K12, q], W[_K22, q]), _in3(h, W[_Y3, q], W[_K13, q], W[_K23, q]),
                W[_I0, q], W[_UL, q], c, W[_DR, q])
        for q in range(n):
            h = W[_H, q]
            W[_K41, q], W[_K42, q], W[_K43, q] = _f(
                t, W[_TR, q] + _C4 * h, _in4(h, W[_Y1, q], W[_K11, q], W[_K21, q], W[_K31, q]),
                _in4(h, W[_Y2, q], W[_K12, q], W[_K22, q], W[_K32, q]),
                _in4(h, W[_Y3, q], W[_K13, q], W[_K23, q], W[_K33, q]), W[_I0, q], W[_UL, q], c, W[_DR, q])
        for q in range(n):
            h = W[_H, q]
            W[_K51, q], W[_K52, q], W[_K53, q] = _f(
                t, W[_TR, q] + _C5 * h, _in5(h, W[_Y1, q], W[_K11, q], W[_K21, q], W[_K31, q], W[_K41, q]),
                _in5(h, W[_Y2, q], W[_K12, q], W[_K22, q], W[_K32, q], W[_K42, q]),
                _in5(h, W[_Y3, q], W[_K13, q], W[_K23, q], W[_K33, q], W[_K43, q]), W[_I0, q], W[_UL, q], c,
                W[_DR, q])
        for q in range(n):
            h = W[_H, q]
            W[_K61, q], W[_K62, q], W[_K63, q] = _f(
                t, W[_TR, q] + h,
                _in6(h, W[_Y1, q], W[_K11, q], W[_K21, q], W[_K31, q], W[_K41, q], W[_K51, q]),
                _in6(h, W[_Y2, q], W[_K12, q], W[_K22, q], W[_K32, q], W[_K42, q], W[_K52, q]),
                _in6(h, W[_Y3, q], W[_K13, q], W[_K23, q], W[_K33, q], W[_K43, q], W[_K53, q]),
                W[_I0, q], W[_UL, q], c, W[_DR, q])
        for q in range(n):
            h = W[_H, q]
            z1 = _sol5(h, W[_Y1, q], W[_K11, q], W[_K31, q], W[_K41, q], W[_K51, q], W[_K61, q])
            z2 = _sol5(h, W[_Y2, q], W[_K12, q], W[_K32, q], W[_K42, q], W[_K52, q], W[_K62, q])
            z3 = _sol5(h, W[_Y3, q], W[_K13, q], W[_K33, q], W[_K43, q], W[_K53, q], W[_K63, q])
            W[_Z1, q], W[_Z2, q], W[_Z3, q] = z1, z2, z3
            W[_K71, q], W[_K72, q], W[_K73, q] = _f(t, W[_TR, q] + h, z1, z2, z3, W[_I0, q], W[_UL, q], c,
                                                    W[_DR, q])
        tol = c[P_TOL]
        for q in range(n):
            h = W[_H, q]
            W[_ERR, q] = _err_norm(
                _err5(h, W[_K11, q], W[_K31, q], W[_K41, q], W[_K51, q], W[_K61, q], W[_K71, q]),
                _err5(h, W[_K12, q], W[_K32, q], W[_K42, q], W[_K52, q], W[_K62, q], W[_K72, q]),
                _err5(h, W[_K13, q], W[_K33, q], W[_K43, q], W[_K53, q], W[_K63, q], W[_K73, q]), tol)

    return numba.njit(cache=True, error_model='numpy')(stages)


_stages = _stage_loops(_f)
_stages_plain = _stage_loops(_f_plain_i)


@numba.njit(cache=True, error_model='numpy')
def _gather(X: np.ndarray, U: np.ndarray, t: float, duration: float, p: np.ndarray, D: np.ndarray,
            H: np.ndarray, lanes: np.ndarray, n_lanes: int, W: np.ndarray, c) -> None:
    """Lanes ``lanes[:n_lanes]`` into the workspace's first columns: the scalar kernel's set-up before its
    attempt loop (current, segment, first step, the FSAL slope k1)."""
    spool = p[P_TAU_V] > 0.0
    for q in range(n_lanes):
        j = lanes[q]
        W[_ID, q] = j
        W[_Y1, q], W[_Y2, q], W[_Y3, q] = X[0, j], X[1, j], X[2, j]
        ul = limit_current(U[j], p)
        i0 = X[3, j] if spool else ul
        W[_UL, q], W[_I0, q], W[_DR, q] = ul, i0, D[j]
        seg = _current_reversal(duration, i0, ul, p)
        h = _first_step(H[j], seg)
        W[_SEG, q], W[_TR, q], W[_H, q], W[_HC, q] = seg, 0.0, h, h
        W[_ATT, q], W[_REJ, q], W[_FRC, q] = 0.0, 0.0, 0.0
    for q in range(n_lanes):
        W[_K11, q], W[_K12, q], W[_K13, q] = _f(t, 0.0, W[_Y1, q], W[_Y2, q], W[_Y3, q], W[_I0, q],
                                                W[_UL, q], c, W[_DR, q])


@numba.njit(cache=True, error_model='numpy')
def _plan_all(W: np.ndarray, active: int, cap: int, duration: float) -> None:
    """``model._plan`` for the working columns: the step each attempts next."""
    for q in range(active):
        budget, seg, h, last, wanted = _plan(cap, int(W[_ATT, q]), duration, W[_TR, q], W[_SEG, q], W[_H, q])
        W[_SEG, q], W[_H, q], W[_WANT, q] = seg, h, wanted
        W[_LAST, q] = 1.0 if last else 0.0
        W[_BUDGET, q] = 1.0 if budget else 0.0


@numba.njit(cache=True, error_model='numpy')
def _settle_one(W: np.ndarray, q: int, duration: float) -> bool:
    """``model._settle`` for column q (accept or reject its attempt, count it); True when the lane has
    reached the end of the interval."""
    ok, frc, tr, seg, h, hc = _settle(W[_ERR, q], W[_BUDGET, q] != 0.0, W[_LAST, q] != 0.0, duration,
                                      W[_TR, q], W[_SEG, q], W[_H, q], W[_WANT, q], W[_HC, q])
    W[_TR, q], W[_SEG, q], W[_H, q], W[_HC, q] = tr, seg, h, hc
    W[_ATT, q] += 1.0
    if ok:
        W[_Y1, q], W[_Y2, q], W[_Y3, q] = W[_Z1, q], W[_Z2, q], W[_Z3, q]
        W[_K11, q], W[_K12, q], W[_K13, q] = W[_K71, q], W[_K72, q], W[_K73, q]
        W[_FRC, q] += 1.0 if frc else 0.0
    else:
        W[_REJ, q] += 1.0
    return tr >= duration


@numba.njit(cache=True, error_model='numpy')
def _retire(W: np.ndarray, q: int, active: int, X: np.ndarray, H: np.ndarray, work: np.ndarray,
            duration: float, p: np.ndarray) -> None:
    """Column q's lane is done: write it out (state, carried step, work) and move the last working column
    (``active`` - 1) into column q."""
    j = int(W[_ID, q])
    X[0, j], X[1, j], X[2, j] = W[_Y1, q], W[_Y2, q], W[_Y3, q]
    X[3, j] = _current(duration, W[_I0, q], W[_UL, q], p)
    H[j] = W[_HC, q]
    work[0, j] += int(W[_ATT, q])
    work[1, j] += int(W[_REJ, q])
    work[2, j] += int(W[_FRC, q])
    last = active - 1
    if q < last:
        for r in range(N_ROWS):
            W[r, q] = W[r, last]


@numba.njit(cache=True, error_model='numpy')
def advance_lanes(X: np.ndarray, U: np.ndarray, t: float, duration: float, p: np.ndarray, D: np.ndarray,
                  H: np.ndarray, lanes: np.ndarray, n_lanes: int, W: np.ndarray, work: np.ndarray) -> None:
    """Advance the lanes ``lanes[:n_lanes]`` of ``X`` (4, L) over ``duration`` [s] from t [s], holding
    command ``U[j]`` [A] with random sample ``D[j]`` [m/s], starting from carried step ``H[j]`` [s]
    (updated to the step to carry on). ``W``: a ``workspace`` of at least n_lanes columns; ``work`` (3, L)
    int64 accumulates attempts, rejected, forced per lane."""
    cap = max(int(p[P_MAXSUB]), 1)
    c = _rhs_consts(p)
    plain = plain_plant(p)
    _gather(X, U, t, duration, p, D, H, lanes, n_lanes, W, c)
    active = n_lanes
    while active > 0:
        _plan_all(W, active, cap, duration)
        if plain:
            _stages_plain(W, active, t, c)
        else:
            _stages(W, active, t, c)
        q = 0
        while q < active:
            if _settle_one(W, q, duration):
                _retire(W, q, active, X, H, work, duration, p)
                active -= 1
            else:
                q += 1
