"""Example FMUs built here from Python classes (pythonfmu for FMI 2.0, pythonfmu3 for FMI 3.0), and
damaged copies of an FMU (zip and modelDescription surgery): what the FMU tests run and what a user can
try ``model:=fmu`` with before bringing an FMU of their own (docs/fmu.md). Nothing is downloaded;
``build(name, dir)`` needs pythonfmu / pythonfmu3 (requirements.txt).

- ``Oscillator`` (FMI 2.0, no inputs): x'' = -w^2 x, each step an exact rotation, so position and velocity
  are A cos(w t), -A w sin(w t) to rounding (analytic solution).
- ``Feedthrough`` (FMI 2.0, one real input u): y = gain u (direct feed-through), an integrator
  position' = u, load_pressure = 2 u; a failing variant discards every step from ``fail_after`` s on.
- ``Stair`` (FMI 3.0, time events): counter += 1 at every multiple of 0.1 s (an internal time event).
- ``Decay`` (FMI 3.0, no inputs): x' = -k x, exact per step: x0 exp(-k t).
- ``BouncingBall`` (FMI 3.0, no inputs, state events): free fall from h0, bounce at h = 0 with
  restitution e (the impact found inside ``doStep``, exact ballistic pieces): h0 - g t^2/2 until
  t1 = sqrt(2 h0/g), then e g t1 (t - t1) - g (t - t1)^2/2, ...
- ``Stubborn`` (FMI 2.0, one input): every ``doStep`` fails (returns fmi2Discard): refused at start-up.

Damaged copies: ``truncated``, ``corrupted`` (CRC errors), ``model_exchange_only``, ``rewrite`` (members
dropped, e.g. the binaries; modelDescription edited), ``fmi_version`` (another fmiVersion).
"""
from __future__ import annotations

import re
import shutil
import textwrap
import zipfile
from pathlib import Path

OSCILLATOR = '''
import math
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real

class Oscillator(Fmi2Slave):
    description = "harmonic oscillator x'' = -w^2 x, exact rotation per step"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.w = 2.0 * math.pi
        self.amplitude = 0.1
        self.x = 0.1
        self.v = 0.0
        self.register_variable(Real('w', causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable, description='angular frequency'))
        self.register_variable(Real('amplitude', causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed, description='initial position'))
        self.register_variable(Real('x', causality=Fmi2Causality.output, initial=Fmi2Initial.exact))
        self.register_variable(Real('v', causality=Fmi2Causality.output, initial=Fmi2Initial.exact))

    def exit_initialization_mode(self):
        self.x, self.v = self.amplitude, 0.0

    def do_step(self, t, h):
        c, s = math.cos(self.w * h), math.sin(self.w * h)
        self.x, self.v = c * self.x + s * self.v / self.w, -self.w * s * self.x + c * self.v
        return True
'''

FEEDTHROUGH = '''
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real

class Feedthrough(Fmi2Slave):
    description = 'y = gain u (feed-through), position integrates u'

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.gain = 3.0
        self.fail_after = -1.0
        self.u = 0.0
        self.y = 0.0
        self.position = 0.0
        self.load_pressure = 0.0
        self.steps = 0
        self.register_variable(Real('gain', causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable, description='feed-through gain'))
        self.register_variable(Real('fail_after', causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed,
                                    description='discard every step from this time on (< 0: never)'))
        self.register_variable(Real('u', causality=Fmi2Causality.input))
        self.register_variable(Real('y', causality=Fmi2Causality.output, initial=Fmi2Initial.exact))
        self.register_variable(Real('position', causality=Fmi2Causality.output, initial=Fmi2Initial.exact))
        self.register_variable(Real('load_pressure', causality=Fmi2Causality.output,
                                    initial=Fmi2Initial.exact))
        self.register_variable(Integer('steps', causality=Fmi2Causality.output, initial=Fmi2Initial.exact,
                                       variability=Fmi2Variability.discrete))

    def do_step(self, t, h):
        if 0.0 <= self.fail_after <= t:
            return False
        self.position += self.u * h
        self.y = self.gain * self.u
        self.load_pressure = 2.0 * self.u
        self.steps += 1
        return True
'''

STAIR = '''
from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64, Int32

class Stair(Fmi3Slave):
    description = 'counter += 1 at every multiple of period (time events)'

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.period = 0.1
        self.counter = 0
        self.level = 0.0
        self.register_variable(Float64('time', causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64('period', causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.fixed, start=0.1))
        self.register_variable(Int32('counter', causality=Fmi3Causality.output,
                                     variability=Fmi3Variability.discrete))
        self.register_variable(Float64('level', causality=Fmi3Causality.output))

    def do_step(self, t, h):
        self.time = t + h
        while (self.counter + 1) * self.period <= self.time + 1e-12:
            self.counter += 1
        self.level = 0.01 * self.counter
        return True
'''

DECAY = '''
import math
from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64

class Decay(Fmi3Slave):
    description = "x' = -k x, exact per step"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.k = 3.0
        self.x0 = 0.2
        self.x = 0.2
        self.register_variable(Float64('time', causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64('k', causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.tunable, start=3.0))
        self.register_variable(Float64('x0', causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.fixed, start=0.2))
        self.register_variable(Float64('x', causality=Fmi3Causality.output))

    def exit_initialization_mode(self):
        self.x = self.x0

    def do_step(self, t, h):
        self.time = t + h
        self.x = self.x * math.exp(-self.k * h)
        return True
'''

BOUNCING_BALL = '''
import math
from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64, Int32

class BouncingBall(Fmi3Slave):
    description = 'ball dropped from h0, bounces with restitution e (state events inside doStep)'

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.g = 9.81
        self.e = 0.7
        self.h0 = 1.0
        self.h = 1.0
        self.v = 0.0
        self.bounces = 0
        self.register_variable(Float64('time', causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64('g', causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.fixed, start=9.81))
        self.register_variable(Float64('e', causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.tunable, start=0.7))
        self.register_variable(Float64('h0', causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.fixed, start=1.0))
        self.register_variable(Float64('h', causality=Fmi3Causality.output))
        self.register_variable(Float64('v', causality=Fmi3Causality.output))
        self.register_variable(Int32('bounces', causality=Fmi3Causality.output,
                                     variability=Fmi3Variability.discrete))

    def exit_initialization_mode(self):
        self.h, self.v, self.bounces = self.h0, 0.0, 0

    def do_step(self, t, dt):
        left = dt
        while left > 0.0:
            # time to the ground from (h, v): h + v s - g s^2/2 = 0
            s = (self.v + math.sqrt(self.v * self.v + 2.0 * self.g * self.h)) / self.g
            if s >= left or self.h <= 0.0 and self.v <= 0.0 and self.bounces > 200:
                self.h = self.h + self.v * left - 0.5 * self.g * left * left
                self.v = self.v - self.g * left
                break
            self.v = -self.e * (self.v - self.g * s)   # the state event: impact, velocity reversed
            self.h = 0.0
            self.bounces += 1
            left -= s
        self.time = t + dt
        return True
'''

STUBBORN = '''
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Real

class Stubborn(Fmi2Slave):
    description = 'every doStep is discarded'

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.valve_current = 0.0
        self.position = 0.0
        self.register_variable(Real('valve_current', causality=Fmi2Causality.input))
        self.register_variable(Real('position', causality=Fmi2Causality.output, initial=Fmi2Initial.exact))

    def do_step(self, t, h):
        return False
'''

SOURCES = {'Oscillator': (OSCILLATOR, 2), 'Feedthrough': (FEEDTHROUGH, 2), 'Stair': (STAIR, 3),
           'Decay': (DECAY, 3), 'BouncingBall': (BOUNCING_BALL, 3),
           'Stubborn': (STUBBORN, 2)}


def build(name: str, out_dir: Path) -> Path:
    """Build the FMU ``name`` (a key of ``SOURCES``) into ``out_dir``; returns its path."""
    src, version = SOURCES[name]
    work = Path(out_dir) / f'src_{name}'
    work.mkdir(parents=True, exist_ok=True)
    script = work / f'{name.lower()}.py'
    script.write_text(textwrap.dedent(src))
    if version == 2:
        from pythonfmu.builder import FmuBuilder
    else:
        from pythonfmu3.builder import FmuBuilder
    return Path(FmuBuilder.build_FMU(script, dest=Path(out_dir)))


def rewrite(src: Path, dst: Path, *, drop_prefix: str = '', xml=None) -> Path:
    """A copy of the FMU ``src`` without the members under ``drop_prefix`` and with its
    modelDescription.xml passed through ``xml(text) -> text``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, 'w', zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if drop_prefix and item.filename.startswith(drop_prefix):
                continue
            data = zin.read(item.filename)
            if item.filename == 'modelDescription.xml' and xml is not None:
                data = xml(data.decode()).encode()
            zout.writestr(item, data)
    return dst


def model_exchange_only(src: Path, dst: Path) -> Path:
    """The FMU with its CoSimulation element renamed ModelExchange (a model-exchange-only FMU)."""
    return rewrite(src, dst, xml=lambda t: t.replace('<CoSimulation', '<ModelExchange').replace(
        '</CoSimulation>', '</ModelExchange>'))


def truncated(src: Path, dst: Path) -> Path:
    """The FMU cut to half its length (a damaged download)."""
    data = Path(src).read_bytes()
    Path(dst).write_bytes(data[:len(data) // 2])
    return dst


def corrupted(src: Path, dst: Path) -> Path:
    """The FMU with bytes flipped inside its compressed members (CRC errors)."""
    shutil.copy(src, dst)
    data = bytearray(Path(dst).read_bytes())
    for i in range(200, min(len(data) - 200, 4000), 97):
        data[i] ^= 0xFF
    Path(dst).write_bytes(bytes(data))
    return dst


def fmi_version(src: Path, dst: Path, version: str = '1.0') -> Path:
    """The FMU with its modelDescription's fmiVersion attribute set to ``version``."""
    return rewrite(src, dst,
                   xml=lambda t: re.sub(r'fmiVersion="[^"]*"', f'fmiVersion="{version}"', t, count=1))
