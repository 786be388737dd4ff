"""FMU plants: an FMI 2.0 / 3.0 co-simulation FMU as the plant (pure, no rclpy; fmpy underneath).

``open_fmu(path, mapping)`` reads and checks an FMU and returns an ``FmuModel``, or raises ``FmuRefused``
with the reason (missing or damaged file, model-exchange-only FMU, no binary for this platform, a mapping
that names a variable the FMU lacks or cannot be used that way). ``FmuModel`` runs one instance:
``initialize(values)`` (instantiate, set parameters, initialisation mode, as ``fmpy.simulate_fmu`` does),
``step(u, t, h)`` (set the mapped input, one ``doStep``), ``outputs`` (every numeric output, in
modelDescription order), ``set_parameter`` (tunable parameters between steps). ``FmuSession`` is the
``PlantSession`` whose ticks are ``doStep`` calls: the command rules, counters, watchdog and realtime
accounting are the built-in plant's (inherited), only integration, sampling and reset differ.

Lockstep equals ``fmpy.simulate_fmu(fmi_type='CoSimulation', output_interval=dt)`` step for step: the
communication points are ``t_k = k*dt`` and the step sizes ``t_{k+1} - t_k`` (fmpy's arithmetic), the
input is set before each ``doStep``, the tolerance is the default experiment's, no stop time unless
``stop_time`` is given. A ``doStep`` that fails, discards or asks to terminate freezes the plant (outputs
held, valve input 0 A) until the next reset, and is counted (``fmu_failed_steps``).
"""
from __future__ import annotations

import ctypes
import math
import os
import shutil
import zipfile
from dataclasses import dataclass, field

import numpy as np

from .model import PlantParams
from .session import PlantSession

#: the lab's own exported FMU (``tools/ehss fmu export``) names; the mapping parameters' defaults
DEFAULT_INPUT = 'valve_current'
DEFAULT_POSITION = 'position'
DEFAULT_VELOCITY = 'velocity'
DEFAULT_LOAD_PRESSURE = 'load_pressure'

FMU_COUNTERS = ('fmu_failed_steps',)

_FLOAT_TYPES = ('Real', 'Float64', 'Float32')
_INT_TYPES = ('Integer', 'Enumeration', 'Int8', 'UInt8', 'Int16', 'UInt16', 'Int32', 'UInt32', 'Int64',
              'UInt64')
_NUMERIC = _FLOAT_TYPES + _INT_TYPES + ('Boolean',)


class FmuRefused(ValueError):
    """An FMU (or a mapping onto it) that cannot be run; ``str(exc)`` is the reason."""


@dataclass(frozen=True)
class FmuMapping:
    """Which FMU variables are the plant's: the input the valve current drives and the outputs read as
    position [m], velocity [m/s], load pressure [Pa] and acceleration [m/s^2] ('' = not mapped: the
    input is not driven, an output is published as NaN)."""

    input: str = DEFAULT_INPUT
    position: str = DEFAULT_POSITION
    velocity: str = DEFAULT_VELOCITY
    load_pressure: str = DEFAULT_LOAD_PRESSURE
    acceleration: str = ''


@dataclass(frozen=True)
class FmuVariable:
    """One model variable as the plant uses it (types as the FMI version names them)."""

    name: str
    vr: int
    type: str
    causality: str
    variability: str
    start: object = None
    min: float | None = None
    max: float | None = None
    unit: str = ''
    description: str = ''

    @property
    def kind(self) -> str:
        """ROS parameter kind: double, integer, bool or string."""
        if self.type in _FLOAT_TYPES:
            return 'double'
        if self.type in _INT_TYPES:
            return 'integer'
        if self.type == 'Boolean':
            return 'bool'
        return 'string'


@dataclass
class _Group:
    """Variables of one type read or written in one call (ctypes arrays built once)."""

    type: str
    names: list[str] = field(default_factory=list)
    vrs: list[int] = field(default_factory=list)
    index: list[int] = field(default_factory=list)   # position in FmuModel.output_names


def _text(v: object) -> str:
    return '' if v is None else str(v)


def _unit_of(v) -> str:
    unit = getattr(v, 'unit', None)
    if unit is None and getattr(v, 'declaredType', None) is not None:
        unit = getattr(v.declaredType, 'unit', None)
    return _text(unit)


def _bound(v, name: str) -> float | None:
    x = getattr(v, name, None)
    if x is None and getattr(v, 'declaredType', None) is not None:
        x = getattr(v.declaredType, name, None)
    try:
        return None if x is None else float(x)
    except (TypeError, ValueError):
        return None


def _start(v) -> object:
    s = v.start
    if s is None:
        return None
    kind = FmuVariable(v.name, 0, v.type, '', '').kind
    try:
        if kind == 'double':
            return float(s)
        if kind == 'integer':
            return int(s)
        if kind == 'bool':
            return s if isinstance(s, bool) else str(s).strip().lower() in ('true', '1')
        return str(s)
    except (TypeError, ValueError):
        return None


def read_variables(md) -> list[FmuVariable]:
    """The scalar model variables of a modelDescription (fmpy's ``read_model_description``)."""
    out = []
    for v in md.modelVariables:
        if getattr(v, 'dimensions', None):
            continue   # FMI 3.0 arrays: not mapped, not published (docs/fmu.md, limits)
        out.append(FmuVariable(v.name, int(v.valueReference), v.type, v.causality or 'local',
                               v.variability or 'continuous', _start(v), _bound(v, 'min'), _bound(v, 'max'),
                               _unit_of(v), _text(v.description)))
    return out


def _platform_dir(md) -> str:
    import fmpy
    return fmpy.platform_tuple if md.fmiVersion.startswith('3.') else fmpy.platform


def _archive_members(path: str) -> set[str]:
    """The member names of the FMU archive at ``path``; ``FmuRefused`` when it is missing or damaged."""
    if not path:
        raise FmuRefused('fmu_path is empty: give the FMU file to run (-p fmu_path:=plant.fmu)')
    if not os.path.isfile(path):
        raise FmuRefused(f'FMU file {path!r} does not exist')
    if not zipfile.is_zipfile(path):
        raise FmuRefused(f'{path!r} is not an FMU (not a zip archive: damaged or the wrong file)')
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
            names = set(z.namelist())
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise FmuRefused(f'{path!r} is damaged: {e}') from None
    if bad is not None:
        raise FmuRefused(f'{path!r} is damaged: member {bad!r} fails its CRC check')
    if 'modelDescription.xml' not in names:
        raise FmuRefused(f'{path!r} has no modelDescription.xml: not an FMU')
    return names


def _fmi_version(path: str) -> str:
    """The fmiVersion attribute of the FMU's modelDescription.xml ('' when it has none)."""
    import xml.etree.ElementTree as ET
    try:
        with zipfile.ZipFile(path) as z, z.open('modelDescription.xml') as f:
            for _event, elem in ET.iterparse(f, events=('start',)):
                return str(elem.get('fmiVersion', ''))   # the root element
    except ET.ParseError as e:
        raise FmuRefused(f'{path!r}: its modelDescription.xml is not well-formed XML: {e}') from None
    return ''


def check_fmu(path: str, mapping: FmuMapping):
    """Read ``path`` and check it can run as a plant with ``mapping``; returns fmpy's model description.

    Raises ``FmuRefused`` with the reason."""
    import fmpy
    names = _archive_members(path)
    version = _fmi_version(path)
    if not (version == '2.0' or version.startswith('3.')):
        raise FmuRefused(f'{path!r} is an FMI {version or "(no fmiVersion)"} FMU: only FMI 2.0 and 3.0 '
                         'co-simulation FMUs are supported (export it as FMI 2.0 or 3.0)')
    try:
        md = fmpy.read_model_description(path, validate=False)
    except Exception as e:  # noqa: BLE001 - fmpy raises plain Exceptions for bad XML
        raise FmuRefused(f'{path!r}: its modelDescription.xml cannot be read: {e}') from None
    if md.coSimulation is None:
        kinds = [k for k, a in (('model exchange', 'modelExchange'), ('scheduled execution',
                                                                      'scheduledExecution'))
                 if getattr(md, a, None) is not None]
        raise FmuRefused(f'{path!r} has no co-simulation interface (only {", ".join(kinds) or "none"}): '
                         'the plant runs co-simulation FMUs only (export it for co-simulation)')
    plat = _platform_dir(md)
    ident = md.coSimulation.modelIdentifier
    lib = f'binaries/{plat}/{ident}{fmpy.sharedLibraryExtension}'
    if lib not in names:
        have = sorted({n.split('/')[1] for n in names if n.startswith('binaries/') and n.count('/') >= 2})
        raise FmuRefused(f'{path!r} has no binary for this platform ({lib} is missing; it has: '
                         f'{", ".join(have) or "no binaries"}; source-only FMUs are not compiled here)')
    check_mapping(read_variables(md), mapping)
    return md


def check_mapping(variables: list[FmuVariable], mapping: FmuMapping) -> None:
    """Raise ``FmuRefused`` when the mapping names a variable the FMU lacks or cannot serve."""
    by_name = {v.name: v for v in variables}
    outputs = [v.name for v in variables if v.causality == 'output']
    inputs = [v.name for v in variables if v.causality == 'input']
    if mapping.input:
        v = by_name.get(mapping.input)
        if v is None or v.causality != 'input':
            what = ('has no variable of that name' if v is None else
                    f'has {mapping.input!r} with causality {v.causality}, not input')
            raise FmuRefused(f'fmu_input = {mapping.input!r}: the FMU {what} (its inputs: '
                             f'{", ".join(inputs) or "none"}; "" = drive no input)')
        if v.type not in _FLOAT_TYPES:
            raise FmuRefused(f'fmu_input = {mapping.input!r} is of type {v.type}: the valve current needs a '
                             'real (Float64/Float32) input')
    for param, name in (('fmu_position', mapping.position), ('fmu_velocity', mapping.velocity),
                        ('fmu_load_pressure', mapping.load_pressure),
                        ('fmu_acceleration', mapping.acceleration)):
        if not name:
            continue
        v = by_name.get(name)
        if v is None or v.causality != 'output':
            what = ('has no variable of that name' if v is None else
                    f'has {name!r} with causality {v.causality}, not output')
            raise FmuRefused(f'{param} = {name!r}: the FMU {what} (its outputs: '
                             f'{", ".join(outputs) or "none"}; "" = not mapped)')
        if v.type not in _NUMERIC:
            raise FmuRefused(f'{param} = {name!r} is of type {v.type}: a numeric output is needed')


def tunable_parameters(variables: list[FmuVariable]) -> list[FmuVariable]:
    """The parameters a user may set: causality parameter, variability fixed or tunable, scalar, of a
    type a ROS parameter can hold."""
    return [v for v in variables if v.causality == 'parameter' and v.variability in ('fixed', 'tunable')
            and v.type in _NUMERIC + ('String',) and v.start is not None]


class FmuModel:
    """One instance of a checked FMU (see the module docstring). Not thread-safe."""

    def __init__(self, path: str, md, mapping: FmuMapping, stop_time: float = 0.0) -> None:
        from fmpy import extract
        self.path = path
        self.md = md
        self.mapping = mapping
        self.fmi3 = md.fmiVersion.startswith('3.')
        self.stop_time = float(stop_time)
        self.variables = read_variables(md)
        self.parameters = tunable_parameters(self.variables)
        self.values: dict[str, object] = {}        # parameters set away from their start values
        self.applied: dict[str, object] = {}       # ... as applied at the last initialisation
        by_name = {v.name: v for v in self.variables}
        self._by_name = by_name
        outs = [v for v in self.variables if v.causality == 'output' and v.type in _NUMERIC]
        self.output_names = [v.name for v in outs]
        self.outputs = np.full(len(outs), np.nan)
        self.tolerance = None
        exp = md.defaultExperiment
        if exp is not None and exp.tolerance is not None:
            self.tolerance = float(exp.tolerance)
        self._unzipdir = extract(path)
        self._fmu = None
        self._component_ok = False
        self._groups = self._make_groups(outs)
        self.index = {n: i for i, n in enumerate(self.output_names)}
        self._in_vr = None
        if mapping.input:
            iv = by_name[mapping.input]
            self._in_vr = (ctypes.c_uint32 * 1)(iv.vr)
            self._in_val = ((ctypes.c_float if iv.type == 'Float32' else ctypes.c_double) * 1)(0.0)
            self._in_type = iv.type
        self.failure = ''   # why the last doStep failed ('' = none since initialize)

    # ------------------------------------------------------------------ set-up
    def _make_groups(self, outs: list[FmuVariable]) -> list[_Group]:
        groups: dict[str, _Group] = {}
        for i, v in enumerate(outs):
            t = v.type
            if not self.fmi3 and t == 'Enumeration':
                t = 'Integer'
            if self.fmi3 and t == 'Enumeration':
                t = 'Int64'
            g = groups.setdefault(t, _Group(t))
            g.names.append(v.name)
            g.vrs.append(v.vr)
            g.index.append(i)
        return list(groups.values())

    def _bind_getters(self) -> None:
        """ctypes arrays and the raw getter of each output group (one call per type and tick)."""
        f = self._fmu
        self._getters = []
        for g in self._groups:
            n = len(g.vrs)
            vrs = (ctypes.c_uint32 * n)(*g.vrs)
            if self.fmi3:
                ctype = {'Float64': ctypes.c_double, 'Float32': ctypes.c_float, 'Int8': ctypes.c_int8,
                         'UInt8': ctypes.c_uint8, 'Int16': ctypes.c_int16, 'UInt16': ctypes.c_uint16,
                         'Int32': ctypes.c_int32, 'UInt32': ctypes.c_uint32, 'Int64': ctypes.c_int64,
                         'UInt64': ctypes.c_uint64, 'Boolean': ctypes.c_bool}[g.type]
                fn = getattr(f, f'fmi3Get{g.type}')
                vals = (ctype * n)()
                self._getters.append((lambda fn=fn, vrs=vrs, vals=vals, n=n: fn(f.component, vrs, n, vals, n),
                                      np.ctypeslib.as_array(vals), np.asarray(g.index)))
            else:
                ctype = {'Real': ctypes.c_double, 'Integer': ctypes.c_int, 'Boolean': ctypes.c_int}[g.type]
                fn = getattr(f, f'fmi2Get{g.type}')
                vals = (ctype * n)()
                self._getters.append((lambda fn=fn, vrs=vrs, vals=vals, n=n: fn(f.component, vrs, n, vals),
                                      np.ctypeslib.as_array(vals), np.asarray(g.index)))
        if self._in_vr is not None:
            name = ('fmi3SetFloat32' if self._in_type == 'Float32' else 'fmi3SetFloat64') if self.fmi3 \
                else 'fmi2SetReal'
            fn = getattr(f, name)
            vr, val = self._in_vr, self._in_val
            if self.fmi3:
                self._set_in = lambda: fn(f.component, vr, 1, val, 1)
            else:
                self._set_in = lambda: fn(f.component, vr, 1, val)

    def initialize(self) -> None:
        """A fresh instance at t = 0 with the parameters of ``values`` (the start state; any previous
        instance is freed): instantiate, parameters, initialisation mode, outputs read."""
        from fmpy.simulation import instantiate_fmu
        self.free()
        self._fmu = instantiate_fmu(self._unzipdir, self.md, 'CoSimulation')
        self._component_ok = True
        f = self._fmu
        stop = self.stop_time if self.stop_time > 0 else None
        if self.fmi3:
            self._set_values(self.values)
            f.enterInitializationMode(tolerance=self.tolerance, startTime=0.0, stopTime=stop)
        else:
            f.setupExperiment(tolerance=self.tolerance, startTime=0.0, stopTime=stop)
            self._set_values(self.values)
            f.enterInitializationMode()
        f.exitInitializationMode()
        self.applied = dict(self.values)
        self.failure = ''
        self._bind_getters()
        self.read_outputs()

    def _set_values(self, values: dict) -> None:
        for name, value in values.items():
            self._set_one(self._by_name[name], value)

    def _set_one(self, v: FmuVariable, value: object) -> None:
        f = self._fmu
        t = v.type
        if self.fmi3:
            setter = {'Float64': f.setFloat64, 'Float32': f.setFloat32, 'Boolean': f.setBoolean,
                      'String': f.setString, 'Enumeration': f.setInt64}.get(t) or getattr(f, f'set{t}')
            setter([v.vr], [value])
        else:
            setter = {'Real': f.setReal, 'Integer': f.setInteger, 'Enumeration': f.setInteger,
                      'Boolean': f.setBoolean, 'String': f.setString}[t]
            setter([v.vr], [value])

    def set_parameter(self, name: str, value: object) -> str:
        """Set a parameter: a tunable one at once (between steps), a fixed one from the next
        ``initialize`` (reset) on. Returns when it takes effect: 'now' or 'reset'."""
        v = self._by_name[name]
        if value == v.start:
            self.values.pop(name, None)
        else:
            self.values[name] = value
        if v.variability == 'tunable' and self._component_ok and not self.failure:
            self._set_one(v, value)
            self.applied[name] = value
            return 'now'
        return 'reset'

    # ------------------------------------------------------------------ stepping
    def read_outputs(self) -> np.ndarray:
        """Every numeric output at the present communication point (``outputs``, in place)."""
        out = self.outputs
        for call, vals, index in self._getters:
            call()
            out[index] = vals
        return out

    def step(self, u: float, t: float, h: float) -> bool:
        """Set the mapped input to ``u`` and ``doStep(t, h)``; read the outputs. False (and ``failure``
        says why) when the step failed, was discarded or the FMU asked to terminate."""
        from fmpy.fmi1 import FMICallException
        if self.failure:
            return False
        try:
            if self._in_vr is not None:
                self._in_val[0] = u
                self._set_in()
            if self.fmi3:
                _event, terminate, early, last = self._fmu.doStep(t, h)
                if terminate:
                    self.failure = f'doStep({t:.9g}, {h:.9g}) asked to terminate the simulation'
                elif early:
                    self.failure = f'doStep({t:.9g}, {h:.9g}) returned early at {last:.9g}'
            else:
                self._fmu.doStep(t, h)
            self.read_outputs()
        except FMICallException as e:
            self.failure = f'doStep({t:.9g}, {h:.9g}): {e}'
        except OSError as e:   # a crash inside the FMU reported by ctypes
            self.failure = f'doStep({t:.9g}, {h:.9g}): {e}'
        if self.failure:
            self._safe_input()
            return False
        return True

    def _safe_input(self) -> None:
        """After a failed step: the valve input to 0 A where the FMU still takes it."""
        if self._in_vr is None:
            return
        try:
            self._in_val[0] = 0.0
            self._set_in()
        except Exception:  # noqa: BLE001 - an FMU in error may refuse any call
            pass

    def probe(self, dt: float) -> None:
        """Start-up check: one ``doStep(0, dt)`` with the valve input at 0 A, then a fresh start state.
        Raises ``FmuRefused`` when that step fails (an FMU that cannot take a single step of the plant's
        tick is refused before anything starts)."""
        ok = self.step(0.0, 0.0, dt)
        failure = self.failure
        try:
            self.initialize()
        except Exception as e:  # noqa: BLE001 - any failure to re-initialise is a refusal
            raise FmuRefused(f'{self.path!r}: re-initialisation after the first step failed: {e}') from None
        if not ok:
            raise FmuRefused(f'{self.path!r}: the first doStep of {dt:g} s fails ({failure}); nothing '
                             'started')

    def output(self, name: str) -> float:
        """A mapped output's present value (NaN when ``name`` is '')."""
        return float(self.outputs[self.index[name]]) if name else math.nan

    # ------------------------------------------------------------------ end
    def free(self) -> None:
        """Terminate and free the instance (if any)."""
        f, self._fmu = self._fmu, None
        if f is None:
            return
        self._component_ok = False
        for call in (f.terminate, f.freeInstance):
            try:
                call()
            except Exception:  # noqa: BLE001 - an FMU in error may refuse terminate
                if call == f.freeInstance:
                    break
        try:
            f.freeLibrary()
        except Exception:  # noqa: BLE001
            pass

    def close(self) -> None:
        """Free the instance and delete the extracted files."""
        self.free()
        shutil.rmtree(self._unzipdir, ignore_errors=True)


def open_fmu(path: str, mapping: FmuMapping, stop_time: float = 0.0) -> FmuModel:
    """Check ``path`` (``check_fmu``), load it and initialise an instance; raises ``FmuRefused`` with the
    reason (an FMU that cannot be instantiated or initialised, e.g. a pythonfmu FMU whose Python
    dependencies are missing here, is refused too)."""
    md = check_fmu(path, mapping)
    model = FmuModel(path, md, mapping, stop_time)
    try:
        model.initialize()
    except Exception as e:  # noqa: BLE001 - any failure to load is a refusal with its reason
        model.close()
        raise FmuRefused(f'{path!r} could not be instantiated and initialised: {e}') from None
    return model


def step_size(k: int, dt: float) -> tuple[float, float]:
    """Communication point and step size of tick k: (k dt, (k+1) dt - k dt) (fmpy's arithmetic)."""
    t = k * dt
    return t, (k + 1) * dt - t


class FmuSession(PlantSession):
    """A ``PlantSession`` whose ticks are ``doStep`` calls of ``fmu`` (see the module docstring)."""

    set_state_refusal = 'an FMU plant has no settable state (use ehss_plant/reset for its start state)'

    def __init__(self, params: PlantParams, fmu: FmuModel, **kwargs) -> None:
        self.fmu = fmu
        super().__init__(params, **kwargs)

    def reset_counters(self) -> None:
        super().reset_counters()
        for name in FMU_COUNTERS:
            self.c[name] = 0

    def reset(self, seed_offset: int | None = None) -> None:
        """The FMU back to its start state (a fresh instance with the present parameters), step 0."""
        super().reset(seed_offset)
        for name in FMU_COUNTERS:
            self.c.setdefault(name, 0)
        self._failed_at: int | None = None
        self.fmu.initialize()

    def set_state(self, position: float, velocity: float, load_pressure: float, reset_step: bool) -> None:
        raise NotImplementedError(self.set_state_refusal)

    def _advance(self, u: float, t: float, h: float) -> float:
        if self.fmu.step(u, t, h):
            return u
        if self.fmu.failure and self._failed_at is None:
            self._failed_at = self.k
            self.c['fmu_failed_steps'] += 1
        return 0.0

    @property
    def failed_at(self) -> int | None:
        """Step whose doStep failed (None: none since the reset)."""
        return self._failed_at

    def integrate(self, u: float) -> None:
        """Tick k -> k+1: one ``doStep(k dt, dt)`` with the input at u [A]."""
        t, h = step_size(self.k, self.dt)
        self.u_applied = self._advance(u, t, h)
        self.k += 1
        self.c['ticks'] += 1

    def integrate_pieces(self, u_start: float, switches: list[tuple[float, float]]) -> None:
        """Tick k -> k+1 in parts (``timing='arrival'``): one ``doStep`` per piece."""
        t0, h = step_size(self.k, self.dt)
        u, f = u_start, 0.0
        for f_next, u_next in switches:
            if f_next > f:
                u = self._advance(u, t0 + f * h, (f_next - f) * h)
                f = f_next
            u = u_next
        if f < 1.0:
            u = self._advance(u, t0 + f * h, (1.0 - f) * h)
        self.u_applied = u
        self.k += 1
        self.c['ticks'] += 1

    def sample(self) -> tuple:
        """The published fields of state k (``PlantSession.sample`` order) from the mapped outputs; the
        model's true terms the FMU does not give are NaN, the true values equal the measured ones."""
        m, f = self.fmu.mapping, self.fmu
        pos, vel, prs = f.output(m.position), f.output(m.velocity), f.output(m.load_pressure)
        nan = math.nan
        return (self.k, self.k * self.dt, pos, vel, prs, f.output(m.acceleration), self.u_applied,
                self.u_good, pos, vel, prs, nan, nan, nan, nan, self.watchdog_closed)

