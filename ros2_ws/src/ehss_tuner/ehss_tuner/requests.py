"""Checks of RunEpisode and Tune requests (pure): every field, with the documented limits.

The tuner node turns a request message into an :class:`EpisodePlan` / :class:`TunePlan` here before
anything on the lab is touched; a field that cannot be served raises a :class:`Refused` subclass whose
text is the reason the caller gets (the node maps the class to an ``ehss_msgs/Result`` code).  Requests
are read by attribute, so any object with the message's fields works (no ROS import).

Limits (:class:`Limits`): an episode may last at most ``max_episode_steps`` plant ticks (node parameter,
default 600,000 = 600 s at 1 kHz: the work and the memory of one episode grow with it); a colony at most
``MAX_COLONY`` bees, a run at most ``MAX_CYCLES`` cycles (the history keeps one record per cycle); at most
``MAX_RIGS`` rigs; seeds below ``MAX_SEED``; reference text and arguments bounded.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from .abc import ABC
from .episodes import validate_gains
from .evaluators import reference_text

__all__ = ['Refused', 'Unsupported', 'NotFound', 'BadValue', 'Limits', 'EpisodePlan', 'TunePlan',
           'episode_plan', 'tune_plan', 'parse_rigs', 'MAX_COLONY', 'MAX_CYCLES', 'MAX_RIGS', 'MAX_SEED']

MAX_COLONY = 10_000
MAX_CYCLES = 100_000
MAX_RIGS = 64
MAX_SEED = 2 ** 62                 # the model adds the plant's seed and needs int64
MAX_REFERENCE_CHARS = 4096
MAX_REFERENCE_ARGS = 64
_NAMESPACE = re.compile(r'^(/[A-Za-z_][A-Za-z0-9_]*)+$')


class Refused(ValueError):
    """A request the tuner will not run; ``str(exc)`` is the reason."""


class Unsupported(Refused):
    """The request asks for something the tuner does not do (unknown evaluator or variant)."""


class NotFound(Refused):
    """A named thing does not exist (controller, gain)."""


class BadValue(Refused):
    """A value is out of range, inconsistent with another field, or over a limit."""


@dataclass(frozen=True)
class Limits:
    """Bounds that depend on the node's parameters."""

    max_episode_steps: int = 600_000
    dt: float = 0.001               # plant tick used to turn a duration into steps (model side)


@dataclass
class EpisodePlan:
    """A checked RunEpisode request."""

    evaluator: str
    controller: str                  # '' : the controller node's present law (hil only)
    names: list[str]
    values: list[float]
    reference: str                   # ReferenceSpec text ('' : the paper's step)
    duration: float
    seed: int
    record_path: str


@dataclass
class TunePlan:
    """A checked Tune goal with its optimiser (not started)."""

    evaluator: str
    controller: str
    names: list[str]
    reference: str
    duration: float
    seed: int
    output_dir: str
    optimiser: ABC
    rigs: list[str] = field(default_factory=list)


def _evaluator(name: str, default: str) -> str:
    ev = name or default
    if ev not in ('model', 'hil'):
        raise Unsupported(f'unknown evaluator {ev!r} (model | hil)')
    return ev


def _controller(law: str, names: list[str]) -> None:
    why = validate_gains(law, names)
    if why:
        raise NotFound(why)


def _duration(duration: float, limits: Limits) -> float:
    d = float(duration)
    if not (d > 0 and math.isfinite(d)):
        raise BadValue(f'duration must be > 0 s and finite (got {duration})')
    steps = d / limits.dt
    if steps > limits.max_episode_steps:
        raise BadValue(f'duration {d:g} s is {steps:.4g} steps at dt {limits.dt:g} s; the limit is '
                       f'max_episode_steps = {limits.max_episode_steps} '
                       f'({limits.max_episode_steps * limits.dt:g} s, a tuner parameter)')
    return d


def _seed(seed: int) -> int:
    s = int(seed)
    if not 0 <= s < MAX_SEED:
        raise BadValue(f'seed must be in [0, 2^62) (got {seed})')
    return s


def _reference(name: str, args) -> str:
    if len(name) > MAX_REFERENCE_CHARS:
        raise BadValue(f'reference text of {len(name)} characters (limit {MAX_REFERENCE_CHARS})')
    if len(args) > MAX_REFERENCE_ARGS:
        raise BadValue(f'{len(args)} reference_args (limit {MAX_REFERENCE_ARGS})')
    from ehss_controller.reference import problem
    try:
        text = reference_text(name, [float(a) for a in args])
    except Exception as exc:  # noqa: BLE001 - any failure of the text is a reason
        raise BadValue(f'bad reference: {exc}') from exc
    why = problem(text) if text else ''   # finite, inside the envelope, its CSV loads
    if why:
        raise BadValue(f'bad reference {text!r}: {why}')
    if text.startswith('multisine') and text.count(';') + 1 > MAX_REFERENCE_ARGS:
        raise BadValue(f'multisine with more than {MAX_REFERENCE_ARGS} frequencies')
    return text


def _record_path(path: str) -> str:
    if not path:
        return ''
    if '\x00' in path or len(path) > 4096:
        raise BadValue('record_path is not a usable path')
    from pathlib import Path
    p = Path(path).expanduser()
    if p.exists() or p.is_symlink():
        raise BadValue(f'record_path {path} exists (not overwritten)')
    for parent in p.parents:  # the nearest existing ancestor must be a writable folder
        if parent.exists():
            if not parent.is_dir():
                raise BadValue(f'record_path {path}: {parent} is not a folder')
            break
    return str(p)


def _total(check):
    """Make a request check total: any exception but :class:`Refused` becomes :class:`BadValue` with its
    text (a validator never crashes its caller)."""
    import functools

    @functools.wraps(check)
    def wrapped(*args, **kwargs):
        try:
            return check(*args, **kwargs)
        except Refused:
            raise
        except Exception as exc:  # noqa: BLE001 - total by contract
            raise BadValue(f'bad request: {exc or type(exc).__name__}') from exc
    return wrapped


@_total
def episode_plan(req, limits: Limits) -> EpisodePlan:
    """Check a RunEpisode request (fields as attributes); raise :class:`Refused` with the reason (never
    another exception)."""
    evaluator = _evaluator(req.evaluator, 'hil')
    controller = req.controller or ('backstepping' if evaluator == 'model' else '')
    names, values = list(req.gain_names), [float(v) for v in req.gain_values]
    _controller(controller or 'backstepping', names)
    if controller:
        why = validate_gains(controller, names, values)
        if why:
            raise BadValue(why)
    elif len(values) != len(names):
        raise BadValue(f'{len(names)} gain names but {len(values)} values')
    return EpisodePlan(evaluator, controller, names, values, _reference(req.reference, req.reference_args),
                       _duration(req.duration, limits), _seed(req.seed), _record_path(req.record_path))


def _bounds_in_range(controller: str, names: list[str], lo: list[float], hi: list[float]) -> None:
    for n, a, b in zip(names, lo, hi, strict=True):
        why = validate_gains(controller, [n], [a]) or validate_gains(controller, [n], [b])
        if why:
            raise BadValue(f'bounds of {n}: {why}')


def _budget(colony: int, cycles: int) -> None:
    """The tuner's resource limits (the optimiser checks its own lower bounds)."""
    if colony > MAX_COLONY:
        raise BadValue(f'colony_size {colony} is above the limit {MAX_COLONY}')
    if cycles > MAX_CYCLES:
        raise BadValue(f'max_cycles {cycles} is above the limit {MAX_CYCLES}')


@_total
def parse_rigs(rigs) -> list[str]:
    """Rig namespaces, normalised to '/a/b'; raise BadValue for an unusable one."""
    out = []
    if len(rigs) > MAX_RIGS:
        raise BadValue(f'{len(rigs)} rigs (limit {MAX_RIGS})')
    for r in rigs:
        ns = '/' + str(r).strip().strip('/') if str(r).strip().strip('/') else ''
        if ns and not _NAMESPACE.match(ns):
            raise BadValue(f'rig namespace {r!r} is not a valid ROS namespace')
        if ns in out:
            raise BadValue(f'rig {ns or "/"} is listed twice')
        out.append(ns)
    return out


@_total
def tune_plan(goal, limits: Limits, default_output_dir: str) -> TunePlan:
    """Check a Tune goal (fields as attributes) and build its optimiser; raise :class:`Refused` with the
    reason.  The optimiser's own arguments (bounds finite and ordered, log_scale, colony >= 4, cycles >= 1,
    variant) are checked by ``ABC`` itself; here what concerns the lab and the tuner's limits."""
    evaluator = _evaluator(goal.evaluator, 'model')
    controller = goal.controller or 'backstepping'
    names = list(goal.gain_names)
    _controller(controller, names)
    if not names:
        raise BadValue('no gains to tune (gain_names is empty)')
    lo, hi = [float(v) for v in goal.lower], [float(v) for v in goal.upper]
    if len(lo) != len(names) or len(hi) != len(names):
        raise BadValue(f'{len(names)} gains but {len(lo)} lower and {len(hi)} upper bounds')
    _budget(int(goal.colony_size), int(goal.max_cycles))
    try:
        opt = ABC(lo, hi, seed=_seed(goal.seed), colony_size=int(goal.colony_size),
                  limit=int(goal.limit) or None,
                  max_cycles=int(goal.max_cycles), max_evaluations=int(goal.max_evaluations) or None,
                  log_scale=[bool(v) for v in goal.log_scale] or None, variant=goal.variant or 'abc',
                  phi_paper=bool(goal.phi_paper))
    except ValueError as exc:
        raise BadValue(str(exc)) from exc
    _bounds_in_range(controller, names, lo, hi)
    duration = _duration(goal.duration, limits)
    ref = _reference(goal.reference, goal.reference_args)
    out = goal.output_dir or default_output_dir
    if '\x00' in out or not out.strip():
        raise BadValue('output_dir is not a usable path')
    rigs = parse_rigs(getattr(goal, 'rigs', []) or [])
    return TunePlan(evaluator, controller, names, ref, duration, _seed(goal.seed), out, opt, rigs)
