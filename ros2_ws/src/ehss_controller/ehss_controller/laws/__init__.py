"""Control laws of ehss-hil (pure, numba): adaptive backstepping, sliding mode, PID, the 1 kHz
sampled-data backstepping and the paper's backstepping as printed.

Public contract (used by the controller node, the closed-loop simulator and the tuner):

- ``LAW_IDS`` / ``LAW_NAMES``: ``backstepping`` 0 (the paper's design re-derived so that it adapts),
  ``smc`` 1, ``pid`` 2, ``backstepping_dt`` 3 (designed for the 1 kHz loop), ``backstepping_paper`` 4
  (the paper's law as printed; defaults = the lab's re-read ``PAPER_REREAD``, the literal reading with its
  Table 2 gains = ``PAPER_BACKSTEPPING``).
- ``GAIN_TABLE[law]``: gain specs (name, default, range, unit, description, tuner range) in kernel order;
  ``gain_vector``, ``gain_names``, ``check_gain``.
- ``control_step(law_id, meas(3), ref(4), gains, cstate, nominal, dt) -> (u, u_unlimited)`` [A]: one
  control period; updates ``cstate`` in place; the current limit is applied here and only here.
- ``init_cstate()``, ``reset_cstate(cstate)``: fresh controller state (adaptive estimates at their
  nominal start, integrators 0).
- ``bumpless_init(law_id, meas, ref, gains, cstate, nominal, u_now, tau)``: prepare ``cstate`` of the
  law being switched to so its first output equals ``u_now`` (PID: integrator preset; others: an offset
  that decays with time constant ``tau`` [s]).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from .backstepping import backstepping_step
from .backstepping_dt import backstepping_dt_step
from .backstepping_paper import backstepping_paper_step
from .common import (
    BACKSTEPPING,
    BACKSTEPPING_DT,
    BACKSTEPPING_PAPER,
    C_BUMP_TAU,
    C_OFFSET,
    C_U_PREV,
    CSTATE_SIZE,
    DEFAULT_CURRENT_LIMIT,
    ESTIMATE_NAMES,
    ESTIMATE_SLOTS,
    GAIN_TABLE,
    LAW_IDS,
    LAW_NAMES,
    N_NOMINAL,
    PAPER_BACKSTEPPING,
    PAPER_REREAD,
    PID,
    PID_KD,
    PID_KI,
    PID_KP,
    SMC,
    GainSpec,
    check_gain,
    gain_names,
    gain_vector,
    law_id,
    law_name,
    limit_current,
    nominal_vector,
)
from .pid import I_SLOT, pid_after_limit, pid_step
from .smc import smc_step

__all__ = [
    'BACKSTEPPING', 'SMC', 'PID', 'BACKSTEPPING_DT', 'BACKSTEPPING_PAPER', 'LAW_IDS', 'LAW_NAMES',
    'GAIN_TABLE', 'GainSpec', 'ESTIMATE_NAMES', 'ESTIMATE_SLOTS', 'CSTATE_SIZE', 'N_NOMINAL',
    'DEFAULT_CURRENT_LIMIT', 'PAPER_BACKSTEPPING', 'PAPER_REREAD',
    'law_id', 'law_name', 'gain_names', 'gain_vector', 'check_gain', 'nominal_vector', 'limit_current',
    'control_step', 'law_output', 'init_cstate', 'reset_cstate', 'bumpless_init', 'estimates',
]


@numba.njit(cache=True)
def law_output(law: int, meas: np.ndarray, ref: np.ndarray, gains: np.ndarray, cstate: np.ndarray,
               nominal: np.ndarray, dt: float) -> float:
    """Raw output of law ``law`` [A] (no offset, no limit); updates the law's own states in cstate."""
    if law == BACKSTEPPING:
        return backstepping_step(meas, ref, gains, cstate, nominal, dt)
    if law == SMC:
        return smc_step(meas, ref, gains, cstate, nominal, dt)
    if law == PID:
        return pid_step(meas, ref, gains, cstate, nominal, dt)
    if law == BACKSTEPPING_DT:
        return backstepping_dt_step(meas, ref, gains, cstate, nominal, dt)
    if law == BACKSTEPPING_PAPER:
        return backstepping_paper_step(meas, ref, gains, cstate, nominal, dt)
    return math.nan


@numba.njit(cache=True)
def control_step(law: int, meas: np.ndarray, ref: np.ndarray, gains: np.ndarray, cstate: np.ndarray,
                 nominal: np.ndarray, dt: float):
    """One control period of length dt [s]: returns (u limited, u unlimited) [A]; updates cstate."""
    u_law = law_output(law, meas, ref, gains, cstate, nominal, dt)
    off = cstate[C_OFFSET]
    u_unl = u_law + off
    if off != 0.0:
        tau = cstate[C_BUMP_TAU]
        cstate[C_OFFSET] = off * math.exp(-dt / tau) if tau > 0.0 else 0.0
    if not math.isfinite(u_unl):
        u_unl = 0.0 if math.isnan(u_unl) else u_unl
    u = limit_current(u_unl, nominal)
    if law == PID:
        pid_after_limit(u, u_unl, gains, cstate, dt)
    cstate[C_U_PREV] = u
    return u, u_unl


def init_cstate() -> np.ndarray:
    """Fresh controller state: every adaptive estimate 0 (the nominal model), integrators 0."""
    return np.zeros(CSTATE_SIZE, dtype=np.float64)


def reset_cstate(cstate: np.ndarray) -> None:
    """Clear adaptive estimates, integrators, offsets and logged errors in place."""
    cstate[:] = 0.0


def bumpless_init(law: int, meas: np.ndarray, ref: np.ndarray, gains: np.ndarray, cstate: np.ndarray,
                  nominal: np.ndarray, u_now: float, tau: float = 0.05) -> float:
    """Prepare ``cstate`` of the law switched to so that its next unlimited output equals ``u_now`` [A].

    PID: the integrator is preset (I = -(u_now + Kp e1 + Kd e2)/Ki) when Ki > 0; every other law (and PID
    with Ki = 0) gets an output offset u_now - u_law that decays with time constant ``tau`` [s]. Adaptive
    estimates are kept. Returns the offset set [A]."""
    law = law_id(law)
    cstate[C_U_PREV] = u_now
    cstate[C_BUMP_TAU] = tau
    cstate[C_OFFSET] = 0.0
    if law == PID and gains[PID_KI] > 0.0:
        e1 = meas[0] - ref[0]
        e2 = meas[1] - ref[1]
        cstate[I_SLOT] = -(u_now + gains[PID_KP] * e1 + gains[PID_KD] * e2) / gains[PID_KI]
        return 0.0
    dry = cstate.copy()
    u_law = law_output(law, np.asarray(meas, np.float64), np.asarray(ref, np.float64), gains, dry, nominal,
                       0.0)
    off = float(u_now - u_law) if math.isfinite(u_law) else 0.0
    cstate[C_OFFSET] = off if tau > 0.0 else 0.0
    return cstate[C_OFFSET]


def estimates(law: str | int, cstate: np.ndarray) -> tuple[tuple[str, ...], np.ndarray]:
    """(names, values) of the law's logged internal states (adaptive estimates / integrator / surface)."""
    name = law_name(law)
    return ESTIMATE_NAMES[name], cstate[list(ESTIMATE_SLOTS[name])].copy()


def _refresh_jit_cache() -> None:
    """Recompile cached kernels when any law source (or the plant model whose valve helpers they inline)
    changed (numba only checks a function's own file)."""
    import sys
    from pathlib import Path

    import ehss_plant.model as plant_model

    from .._jitcache import jitted_in, refresh

    here = Path(__file__).resolve().parent
    mods = [m for name, m in sys.modules.items() if name.startswith(__name__ + '.') or name == __name__]
    refresh(jitted_in(*mods), [*here.glob('*.py'), Path(plant_model.__file__)], 'laws')


_refresh_jit_cache()
