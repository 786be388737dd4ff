"""Reference trajectories r(t) with analytic derivatives up to the third (pure numpy, no rclpy).

The backstepping law needs r, r_dot, r_ddot and r_dddot (paper eqs. 2.4/2.5: e3 = f(xi) - r_ddot and
its derivative needs r_dddot). Every profile is evaluated for a vector of times at once and returns a
(4, n) array ``[r, r_dot, r_ddot, r_dddot]`` in m, m/s, m/s^2, m/s^3.

Profiles (``ReferenceSpec(name, args)``; string form ``name:arg1,arg2,...``; ``key=value`` args allowed):

==============  ==========================================  =======================================
name            args (defaults)                             r(t)
==============  ==========================================  =======================================
``step``        amplitude=0.2, t0=0.0                        A for t >= t0, else 0 (paper: 0.2, 0.3)
``smooth_step`` amplitude=0.2, rise=0.5, t0=0.0              A * s((t - t0)/rise), s = 7th-order smoothstep
``sine``        amplitude=0.05, omega=1.0, phase=0.0         A sin(omega t + phase) (paper: 0.05 sin t)
``multisine``   amplitude=0.05, omegas=1;2;3                 A sum_i sin(omega_i t) (paper: omegas 1, 2, 3)
``chirp``       amplitude=0.05, f0=0.1, f1=2.0, T=20.0       A sin(2 pi (f0 t + (f1-f0) t^2 / 2T)), f1 after T
``csv``         path, column=1                               cubic spline through (t, r) rows of a CSV file
==============  ==========================================  =======================================

The step's derivatives are zero (the Dirac at t0 is not representable); ``smooth_step`` is the profile
to use when a controller should see a reference whose derivatives up to r_dddot are continuous.

Envelope: a spec is accepted only when r and its three derivatives are finite and inside
``ENVELOPE`` at every time (bounds of the analytic peaks, so for any episode length; a CSV profile is
sampled between and at its rows when ``problem`` loads it): |r| <= 10 m (the plant's position envelope,
its ``init_position`` range), |r_dot| <= 100 m/s (about 10x the cylinder's top speed at the valve's
rated current and full supply pressure, ~9 m/s), |r_ddot| <= 1e6 m/s^2, |r_dddot| <= 1e10 m/s^3 (a sine
of 0.01 m at the 1 kHz loop's Nyquist frequency stays inside). ``problem(text)`` is the total check
every validator uses: a reason string or '', never an exception.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: bounds of |r| [m], |r_dot| [m/s], |r_ddot| [m/s^2], |r_dddot| [m/s^3] over the whole profile
ENVELOPE: tuple[float, float, float, float] = (10.0, 100.0, 1e6, 1e10)
_UNITS = ('m', 'm/s', 'm/s^2', 'm/s^3')
_NAMES = ('r', 'r_dot', 'r_ddot', 'r_dddot')
#: max of |s| and its first three derivatives of the 7th-order smoothstep on [0, 1]
_SMOOTHSTEP_PEAKS = (1.0, 2.1875, 7.513188404391613, 52.5)

PROFILES = ('step', 'smooth_step', 'sine', 'multisine', 'chirp', 'csv')

#: argument names and defaults of each profile (in positional order)
PROFILE_ARGS: dict[str, tuple[tuple[str, object], ...]] = {
    'step': (('amplitude', 0.2), ('t0', 0.0)),
    'smooth_step': (('amplitude', 0.2), ('rise', 0.5), ('t0', 0.0)),
    'sine': (('amplitude', 0.05), ('omega', 1.0), ('phase', 0.0)),
    'multisine': (('amplitude', 0.05), ('omegas', (1.0, 2.0, 3.0))),
    'chirp': (('amplitude', 0.05), ('f0', 0.1), ('f1', 2.0), ('T', 20.0)),
    'csv': (('path', ''), ('column', 1)),
}


@dataclass(frozen=True)
class ReferenceSpec:
    """A reference profile: ``name`` (one of ``PROFILES``) and its arguments (see ``PROFILE_ARGS``)."""

    name: str = 'step'
    args: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.name not in PROFILES:
            raise ValueError(f'unknown reference profile {self.name!r}; expected one of {PROFILES}')
        known = {k for k, _ in PROFILE_ARGS[self.name]}
        bad = set(self.args) - known
        if bad:
            raise ValueError(f'profile {self.name!r} has no argument(s) {sorted(bad)}; '
                             f'known: {sorted(known)}')
        if self.name == 'csv' and not self.args.get('path'):
            raise ValueError("profile 'csv' needs a path (csv:/path/file.csv)")
        self._check_values()

    def _check_values(self) -> None:
        """Finite arguments, positive times, and (analytic profiles) inside ``ENVELOPE``; ValueError."""
        for k, v in self.full_args().items():
            if k in ('path', 'omegas', 'column'):
                continue
            if not math.isfinite(float(v)):
                raise ValueError(f'reference argument {k}={v!r} is not finite')
        if self.name in ('smooth_step',) and float(self.full_args()['rise']) <= 0.0:
            raise ValueError('smooth_step rise time must be > 0')
        if self.name == 'chirp' and float(self.full_args()['T']) <= 0.0:
            raise ValueError('chirp duration T must be > 0')
        if self.name == 'multisine':
            _check_omegas(self.full_args()['omegas'])
        if self.name == 'csv' and int(self.full_args()['column']) < 1:
            raise ValueError('csv column must be >= 1 (column 0 is the time)')
        if self.name != 'csv':
            reason = envelope_reason(peaks(self))
            if reason:
                raise ValueError(f'{self.name}: {reason}')

    def full_args(self) -> dict:
        """Arguments with defaults filled in."""
        out = {k: d for k, d in PROFILE_ARGS[self.name]}
        out.update(self.args)
        return out

    def __str__(self) -> str:
        parts = []
        for k, v in self.full_args().items():
            if isinstance(v, tuple | list):
                v = ';'.join(f'{x:g}' for x in v)
            elif isinstance(v, float):
                v = f'{v:g}'
            parts.append(f'{k}={v}')
        return f'{self.name}:' + ','.join(parts)

    @classmethod
    def parse(cls, text: str) -> ReferenceSpec:
        """Parse ``name``, ``name:a,b``, ``name:key=v,...`` or ``name(a, b)``, e.g. ``step:0.3``,
        ``sine:amplitude=0.05,omega=1``, ``multisine:0.05,1;2;3``, ``csv:/tmp/r.csv``."""
        s = text.strip()
        if not s:
            raise ValueError('empty reference spec')
        if '(' in s and s.endswith(')'):
            name, rest = s[:-1].split('(', 1)
        elif ':' in s:
            name, rest = s.split(':', 1)
        else:
            name, rest = s, ''
        name = name.strip()
        if name not in PROFILES:
            raise ValueError(f'unknown reference profile {name!r}; expected one of {PROFILES}')
        return cls(name, _csv_args(rest) if name == 'csv' else _profile_args(name, rest, text))


def _csv_args(rest: str) -> dict:
    """Arguments of ``csv:PATH[,COLUMN]`` (or ``path=..., column=...``)."""
    args: dict = {}
    for pos, tok in enumerate(t.strip() for t in rest.split(',') if t.strip()):
        k, eq, v = (x.strip() for x in tok.partition('='))
        if not eq:
            k, v = ('path', tok) if pos == 0 else ('column', tok)
        if k not in ('path', 'column'):
            raise ValueError(f"profile 'csv' has no argument {k!r}; known: ['path', 'column']")
        args[k] = v if k == 'path' else int(v)
    return args


def _check_omegas(omegas) -> None:
    if not isinstance(omegas, tuple | list) or not omegas:
        raise ValueError('multisine needs at least one frequency (omegas, e.g. 1;2;3)')
    if not all(math.isfinite(float(w)) for w in omegas):
        raise ValueError(f'multisine omegas {";".join(str(w) for w in omegas)} are not all finite')


def peaks(spec: ReferenceSpec) -> tuple[float, float, float, float]:
    """Upper bounds of |r|, |r_dot|, |r_ddot|, |r_dddot| over all t (m, m/s, m/s^2, m/s^3; inf when a
    bound overflows). Analytic for every profile but csv (sampled: loads the file)."""
    a = spec.full_args()
    with np.errstate(all='ignore'):
        if spec.name == 'csv':
            spline, t0, t1 = _csv_spline(a)
            n = int(min(max(20 * len(spline.x), 2000), 1_000_000))
            t = np.unique(np.concatenate([np.linspace(t0, t1, n), spline.x]))
            return tuple(float(np.max(np.abs(spline(t, j)))) for j in range(4))
        amp = abs(np.float64(a['amplitude']))
        if spec.name == 'step':
            out = [amp, 0.0, 0.0, 0.0]
        elif spec.name == 'smooth_step':
            rise = np.float64(a['rise'])
            out = [amp * _SMOOTHSTEP_PEAKS[j] / rise ** j for j in range(4)]
        elif spec.name == 'sine':
            w = abs(np.float64(a['omega']))
            out = [amp * w ** j for j in range(4)]
        elif spec.name == 'multisine':
            w = np.abs(np.asarray(a['omegas'], dtype=np.float64))
            out = [amp * np.sum(w ** j) for j in range(4)]
        else:  # chirp
            f0, f1, T = np.float64(a['f0']), np.float64(a['f1']), np.float64(a['T'])
            p1 = 2 * np.pi * max(abs(f0), abs(f1))
            p2 = 2 * np.pi * abs(f1 - f0) / T
            out = [amp, amp * p1, amp * (p1 ** 2 + p2), amp * (p1 ** 3 + 3 * p1 * p2)]
    return tuple(float(v) if np.isfinite(v) else math.inf for v in out)


def envelope_reason(bounds) -> str:
    """Why peak values ``bounds`` (|r| .. |r_dddot|) leave ``ENVELOPE`` ('' when they stay inside)."""
    for j, (v, lim) in enumerate(zip(bounds, ENVELOPE, strict=True)):
        if not math.isfinite(v):
            return f'{_NAMES[j]} is not finite (overflows) for these arguments'
        if v > lim:
            return (f'|{_NAMES[j]}| reaches {v:.4g} {_UNITS[j]}, above the envelope {lim:g} '
                    f'{_UNITS[j]} (|r| <= {ENVELOPE[0]:g} m, |r_dot| <= {ENVELOPE[1]:g} m/s, '
                    f'|r_ddot| <= {ENVELOPE[2]:g} m/s^2, |r_dddot| <= {ENVELOPE[3]:g} m/s^3)')
    return ''


def problem(spec) -> str:
    """Why a reference spec (text or ``ReferenceSpec``) cannot be run ('' when it can): it must parse,
    its file (csv) load, and r and its derivatives stay finite and inside ``ENVELOPE`` at every time.
    Total: any input gives a reason or '', never an exception."""
    try:
        if not isinstance(spec, ReferenceSpec):
            if not isinstance(spec, str):
                return f'a reference spec must be a string, got {type(spec).__name__}'
            spec = ReferenceSpec.parse(spec)
        if spec.name == 'csv':
            reason = envelope_reason(peaks(spec))
            if reason:
                return f'csv {spec.full_args()["path"]}: {reason}'
        v = evaluate(spec, np.zeros(1))
        if not np.all(np.isfinite(v)):
            return 'the profile is not finite at t = 0'
    except Exception as exc:  # noqa: BLE001 - total by contract: every failure is a reason
        return str(exc) or type(exc).__name__
    return ''


def _profile_args(name: str, rest: str, text: str) -> dict:
    """Numeric arguments of an analytic profile, positional or ``key=value``."""
    names = [k for k, _ in PROFILE_ARGS[name]]
    args: dict = {}
    tokens = [t.strip() for t in rest.split(',') if t.strip()] if rest.strip() else []
    for pos, tok in enumerate(tokens):
        if '=' in tok:
            k, v = (x.strip() for x in tok.split('=', 1))
        else:
            if pos >= len(names):
                raise ValueError(f'too many arguments for profile {name!r}: {text!r}')
            k, v = names[pos], tok
        if k not in names:
            raise ValueError(f'profile {name!r} has no argument {k!r}; known: {names}')
        try:
            args[k] = tuple(float(x) for x in v.split(';') if x) if k == 'omegas' else float(v)
        except ValueError as exc:
            raise ValueError(f'bad number {v!r} for {name}.{k}') from exc
    return args


#: the paper's four reference experiments (section 5)
PAPER_REFERENCES: dict[str, ReferenceSpec] = {
    'step_0.2': ReferenceSpec('step', {'amplitude': 0.2}),
    'step_0.3': ReferenceSpec('step', {'amplitude': 0.3}),
    'sine': ReferenceSpec('sine', {'amplitude': 0.05, 'omega': 1.0}),
    'multisine': ReferenceSpec('multisine', {'amplitude': 0.05, 'omegas': (1.0, 2.0, 3.0)}),
}

#: default reference: the paper's first experiment (r = 0.2 m step)
DEFAULT_REFERENCE = PAPER_REFERENCES['step_0.2']


def _smoothstep7(tau: np.ndarray) -> np.ndarray:
    """s, s', s'', s''' of s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7 on [0, 1] (C3 at both ends)."""
    c = np.clip(tau, 0.0, 1.0)
    inside = (tau > 0.0) & (tau < 1.0)
    s = 35 * c**4 - 84 * c**5 + 70 * c**6 - 20 * c**7
    s1 = (140 * c**3 - 420 * c**4 + 420 * c**5 - 140 * c**6) * inside
    s2 = (420 * c**2 - 1680 * c**3 + 2100 * c**4 - 840 * c**5) * inside
    s3 = (840 * c - 5040 * c**2 + 8400 * c**3 - 4200 * c**4) * inside
    return np.stack([s, s1, s2, s3])


def _load_csv(path: str, column: int):
    from scipy.interpolate import CubicSpline

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f'reference CSV {path!r} not found')
    data = np.loadtxt(p, delimiter=',', comments='#', ndmin=2)
    if data.shape[0] < 2 or data.shape[1] <= column:
        raise ValueError(f'reference CSV {path!r} needs >= 2 rows of t,r (column {column})')
    t, r = data[:, 0], data[:, column]
    if np.any(np.diff(t) <= 0):
        raise ValueError(f'reference CSV {path!r}: time column must increase strictly')
    return CubicSpline(t, r, bc_type='natural', extrapolate=False), float(t[0]), float(t[-1])


_CSV_CACHE: dict[tuple[str, int, float], tuple] = {}


def _step(a: dict, t: np.ndarray, out: np.ndarray) -> None:
    out[0] = np.where(t >= float(a['t0']), float(a['amplitude']), 0.0)


def _smooth_step(a: dict, t: np.ndarray, out: np.ndarray) -> None:
    rise = float(a['rise'])
    s = _smoothstep7((t - float(a['t0'])) / rise)
    amp = float(a['amplitude'])
    for j in range(4):
        out[j] = amp * s[j] / rise**j


def _sine(a: dict, t: np.ndarray, out: np.ndarray) -> None:
    amp, w, ph = float(a['amplitude']), float(a['omega']), float(a['phase'])
    arg = w * t + ph
    out[0] = amp * np.sin(arg)
    out[1] = amp * w * np.cos(arg)
    out[2] = -amp * w**2 * np.sin(arg)
    out[3] = -amp * w**3 * np.cos(arg)


def _multisine(a: dict, t: np.ndarray, out: np.ndarray) -> None:
    amp = float(a['amplitude'])
    for w in a['omegas']:
        w = float(w)
        out[0] += amp * np.sin(w * t)
        out[1] += amp * w * np.cos(w * t)
        out[2] += -amp * w**2 * np.sin(w * t)
        out[3] += -amp * w**3 * np.cos(w * t)


def _chirp(a: dict, t: np.ndarray, out: np.ndarray) -> None:
    amp, f0, f1, T = float(a['amplitude']), float(a['f0']), float(a['f1']), float(a['T'])
    kk = (f1 - f0) / T
    tc = np.clip(t, 0.0, None)
    before = tc <= T
    # phase and its derivatives: linear chirp up to T, then constant frequency f1
    ph = np.where(before, 2 * np.pi * (f0 * tc + 0.5 * kk * tc**2),
                  2 * np.pi * (f0 * T + 0.5 * kk * T**2 + f1 * (tc - T)))
    ph1 = np.where(before, 2 * np.pi * (f0 + kk * tc), 2 * np.pi * f1)
    ph2 = np.where(before, 2 * np.pi * kk, 0.0)
    sn, cs = np.sin(ph), np.cos(ph)
    out[0] = amp * sn
    out[1] = amp * cs * ph1
    out[2] = amp * (-sn * ph1**2 + cs * ph2)
    out[3] = amp * (-cs * ph1**3 - 3 * sn * ph1 * ph2)
    out[:, t < 0.0] = 0.0


def _csv_spline(a: dict):
    path = Path(str(a['path']))
    key = (str(a['path']), int(a['column']), path.stat().st_mtime if path.exists() else 0.0)
    if key not in _CSV_CACHE:
        _CSV_CACHE[key] = _load_csv(str(a['path']), int(a['column']))
    return _CSV_CACHE[key]


def _csv(a: dict, t: np.ndarray, out: np.ndarray) -> None:
    spline, t_first, t_last = _csv_spline(a)
    tc = np.clip(t, t_first, t_last)
    inside = (t >= t_first) & (t <= t_last)
    out[0] = spline(tc)
    for j in range(1, 4):
        out[j] = np.where(inside, spline(tc, j), 0.0)


_EVALUATORS = {'step': _step, 'smooth_step': _smooth_step, 'sine': _sine, 'multisine': _multisine,
               'chirp': _chirp, 'csv': _csv}


def evaluate(spec: ReferenceSpec | str, t: np.ndarray | float) -> np.ndarray:
    """Reference and derivatives at times ``t`` [s]: array (4, n) = [r m, r_dot m/s, r_ddot m/s^2,
    r_dddot m/s^3] (n = t.size; a scalar t gives (4, 1))."""
    if isinstance(spec, str):
        spec = ReferenceSpec.parse(spec)
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    out = np.zeros((4, t.size))
    _EVALUATORS[spec.name](spec.full_args(), t, out)
    return out


def evaluate_one(spec: ReferenceSpec, t: float) -> tuple[float, float, float, float]:
    """(r, r_dot, r_ddot, r_dddot) at one time t [s] (the node's per-step call)."""
    v = evaluate(spec, np.array([t]))[:, 0]
    return float(v[0]), float(v[1]), float(v[2]), float(v[3])
