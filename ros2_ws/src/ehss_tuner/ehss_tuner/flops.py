"""Counted replica of the jitted kernels: how many floating-point operations one tick of plant + law costs.

:func:`replica` rebuilds a numba kernel from its Python source (``py_func``) with every jitted function it
calls replaced by its own replica and ``math`` by a counting shim; fed :class:`Counted` floats (and object
arrays of them), it runs the same operations in the same order as the compiled kernel -- IEEE doubles
both, so the result is the kernel's to the last bits (tested; libm's transcendental functions may differ
from the compiled ones in the last ulp) -- and :data:`COUNTS` tallies them:

- ``add`` (+, -), ``mul`` (*), ``div`` (/): one flop each;
- ``special``: sqrt, exp, tanh, sin, cos, log, ``**`` (counted apart: a library call or a long-latency
  instruction, tens of flops' worth of time each);
- ``cmp``: comparisons (not flops; for the branch count).

Counts are of the source as written: the compiler may fold constants or share common sub-expressions
(e.g. ``h * _A21`` used three times), so they are an upper bound of what the machine executes.
Pure Python; slow (about a microsecond per operation) -- for analysis, never in the tuner's path.
"""

from __future__ import annotations

import builtins
import math
import types
from collections import Counter

import numpy as np

__all__ = ['COUNTS', 'Counted', 'counted_array', 'replica', 'flops', 'reset']

#: operation tallies since the last :func:`reset`
COUNTS: Counter = Counter()


def reset() -> None:
    """Clear :data:`COUNTS`."""
    COUNTS.clear()


def flops(counts: Counter | None = None, special_weight: float = 1.0) -> float:
    """add + mul + div (+ ``special_weight`` x special) of ``counts`` (default :data:`COUNTS`)."""
    c = COUNTS if counts is None else counts
    return c['add'] + c['mul'] + c['div'] + special_weight * c['special']


def _op(kind: str, fn):
    def f(a, b):
        COUNTS[kind] += 1
        return Counted(fn(float(a), float(b)))
    return f


def _cmp(fn):
    def f(a, b):
        COUNTS['cmp'] += 1
        return fn(float(a), float(b))
    return f


class Counted(float):
    """A float whose arithmetic is counted in :data:`COUNTS` (results stay Counted)."""

    __slots__ = ()
    __add__ = _op('add', lambda a, b: a + b)
    __radd__ = _op('add', lambda a, b: b + a)
    __sub__ = _op('add', lambda a, b: a - b)
    __rsub__ = _op('add', lambda a, b: b - a)
    __mul__ = _op('mul', lambda a, b: a * b)
    __rmul__ = _op('mul', lambda a, b: b * a)
    __truediv__ = _op('div', lambda a, b: a / b)
    __rtruediv__ = _op('div', lambda a, b: b / a)
    __pow__ = _op('special', lambda a, b: a ** b)
    __rpow__ = _op('special', lambda a, b: b ** a)
    __lt__ = _cmp(lambda a, b: a < b)
    __le__ = _cmp(lambda a, b: a <= b)
    __gt__ = _cmp(lambda a, b: a > b)
    __ge__ = _cmp(lambda a, b: a >= b)
    __eq__ = _cmp(lambda a, b: a == b)
    __ne__ = _cmp(lambda a, b: a != b)
    __hash__ = float.__hash__

    def __neg__(self) -> Counted:   # a sign flip, not a flop
        return Counted(-float(self))

    def __pos__(self) -> Counted:
        return self

    def __abs__(self) -> Counted:   # a sign clear, not a flop
        return Counted(abs(float(self)))


def counted_array(a) -> np.ndarray:
    """An object array of :class:`Counted` with the values (and shape) of ``a``."""
    a = np.asarray(a, dtype=float)
    out = np.empty(a.shape, dtype=object)
    for idx in np.ndindex(a.shape):
        out[idx] = Counted(a[idx])
    return out


def _special(fn):
    def f(x):
        COUNTS['special'] += 1
        return Counted(fn(float(x)))
    return f


_MATH = types.SimpleNamespace(**{k: getattr(math, k) for k in dir(math) if not k.startswith('_')})
for _name in ('sqrt', 'exp', 'tanh', 'sin', 'cos', 'log', 'atan', 'atan2', 'pow'):
    if _name in ('atan2', 'pow'):
        setattr(_MATH, _name, (lambda fn: lambda a, b: (COUNTS.update(['special']), Counted(fn(a, b)))[1])(
            getattr(math, _name)))
    else:
        setattr(_MATH, _name, _special(getattr(math, _name)))

_NUMBA = types.SimpleNamespace(prange=builtins.range)


def _is_jitted(v) -> bool:
    return hasattr(v, 'py_func') and callable(getattr(v, 'py_func', None))


def replica(kernel, _cache: dict | None = None):
    """The counting replica of jitted ``kernel`` (a numba dispatcher): same source, every jitted callee
    replaced by its replica, ``math`` by the counting shim, ``numba.prange`` by ``range``."""
    cache = {} if _cache is None else _cache
    if id(kernel) in cache:
        return cache[id(kernel)]
    py = kernel.py_func
    g = dict(py.__globals__)
    cells = tuple(types.CellType() for _ in py.__closure__ or ())
    fn = types.FunctionType(py.__code__, g, py.__name__, py.__defaults__, cells or None)
    cache[id(kernel)] = fn
    for name, v in list(g.items()):
        g[name] = _swap(v, cache)
    for cell, old in zip(cells, py.__closure__ or (), strict=True):
        cell.cell_contents = _swap(old.cell_contents, cache)
    return fn


def _swap(v, cache: dict):
    """What a kernel's global or free variable ``v`` becomes in its replica."""
    if _is_jitted(v):
        return replica(v, cache)
    if v is math:
        return _MATH
    if isinstance(v, types.ModuleType) and v.__name__ == 'numba':
        return _NUMBA
    return v


def _kernels() -> dict:
    from ehss_controller import laws
    from ehss_plant import model
    cache: dict = {}
    return {'control_step': replica(laws.control_step, cache), 'measure': replica(model.measure, cache),
            'advance': replica(model._advance, cache)}


def count_ticks(law: str, gains, plant, duration: float = 20.0, seed: int = 0, ticks: int = 200) -> dict:
    """Count the first ``ticks`` ticks of the closed-loop episode (the ``closed_loop`` kernel's own tick:
    measure, law at every tick (1 kHz control = plant tick), plant tick) with the counted replica.

    Returns per tick: ``law`` (measure + ``control_step``) and ``plant`` op tallies (Counters), the plant's
    step ``attempts`` and the replica's measured positions ``pos`` (to compare with the kernel's)."""
    from ehss_controller import laws
    from ehss_controller.closed_loop import _random_streams
    from ehss_controller.reference import DEFAULT_REFERENCE, evaluate
    from ehss_plant.model import PlantParams
    k = _kernels()
    lid = laws.law_id(law)
    p = counted_array(plant.pack())
    nominal = counted_array(laws.nominal_vector(PlantParams(), laws.DEFAULT_CURRENT_LIMIT))
    g = counted_array(np.atleast_1d(np.asarray(gains, dtype=float)))
    cs = counted_array(np.zeros(laws.CSTATE_SIZE))
    n = int(round(duration / plant.dt))
    ref = counted_array(np.ascontiguousarray(evaluate(DEFAULT_REFERENCE, np.arange(n + 1) * plant.dt).T))
    D, noise = _random_streams(plant, n, np.array([seed]))
    x = [Counted(v) for v in plant.initial_state()]
    dt = Counted(plant.dt)
    out = {'law': [], 'plant': [], 'attempts': [], 'pos': []}
    meas = np.empty(3, dtype=object)
    h = Counted(0.0)   # the carried step (step-size carry-over), fresh at the start as in the kernel
    for i in range(int(ticks)):
        reset()
        xa = np.array(x, dtype=object)
        meas[0], meas[1], meas[2] = k['measure'](xa, counted_array(noise[0, i % noise.shape[1]]), p)
        u, _ = k['control_step'](lid, meas, ref[i], g, cs, nominal, dt)
        out['law'].append(Counter(COUNTS))
        out['pos'].append(float(meas[0]))
        reset()
        *x, a, _, _, h = k['advance'](*x, u, Counted(i * plant.dt), dt, p, Counted(D[0, i % D.shape[1]]), h)
        x = [Counted(v) for v in x]
        h = Counted(h)
        out['plant'].append(Counter(COUNTS))
        out['attempts'].append(int(a))
    reset()
    return out


def per_attempt(plant_counts: list[Counter], attempts: list[int]) -> tuple[float, float]:
    """Least-squares fit flops(tick) = fixed + per_attempt x attempts over the counted ticks:
    (fixed, per_attempt) flops of the plant."""
    f = np.array([flops(c) for c in plant_counts])
    a = np.array(attempts, dtype=float)
    if np.ptp(a) == 0:
        return float(f.mean() - a[0] * 0.0), math.nan
    A = np.c_[np.ones_like(a), a]
    (fixed, slope), *_ = np.linalg.lstsq(A, f, rcond=None)
    return float(fixed), float(slope)


def episode_attempts(law: str, gains, plant, duration: float = 20.0, seed: int = 0) -> np.ndarray:
    """The plant integrator's step attempts in every tick of the closed-loop episode (the jitted kernels:
    ``simulate`` for the commands, then ``run_ticks_stats`` replaying them: same states, bit for bit)."""
    from ehss_controller.closed_loop import _random_streams, simulate
    from ehss_plant.model import run_ticks_stats
    tr = simulate(law, gains, plant, duration=duration, seed=seed, record_estimates=False)
    n = tr.u.shape[1] - 1
    D, _ = _random_streams(plant, n, np.array([seed]))
    d = np.ascontiguousarray(np.broadcast_to(D[0], (n,)) if D.shape[1] == 1 else D[0, :n])
    u = np.ascontiguousarray(tr.u[0, :n])
    _, att, _, _ = run_ticks_stats(plant.initial_state(), u, 0.0, plant.pack(), d)
    return att


def tick_work(law: str, gains, plant, duration: float = 20.0, seed: int = 0, ticks: int = 200) -> dict:
    """Flops of one tick of the model evaluator's episode (measure + law + plant tick), from the counted
    replica over the first ``ticks`` ticks and the integrator's attempts over the whole episode."""
    c = count_ticks(law, gains, plant, duration, seed, ticks)
    fixed, per = per_attempt(c['plant'], c['attempts'])
    att = episode_attempts(law, gains, plant, duration, seed)
    law_f = float(np.mean([flops(x) for x in c['law']]))
    mean_att = float(att.mean())
    tot = Counter()
    for x in c['plant']:
        tot.update(x)
    special_per_attempt = tot['special'] / sum(c['attempts'])
    return {'law_flops': law_f, 'law_special': float(np.mean([x['special'] for x in c['law']])),
            'plant_flops_fixed': fixed, 'plant_flops_per_attempt': per,
            'plant_special_per_attempt': special_per_attempt,
            'attempts_per_tick': mean_att, 'attempts_histogram': np.bincount(att).tolist(),
            'flops_per_tick': law_f + fixed + per * mean_att,
            'counted_ticks': int(ticks), 'convention': '+, -, *, / one flop each; sqrt/exp/tanh/pow counted '
                                                         'as one flop and also listed apart (special)'}
