"""The controller node: ``ros2 run ehss_controller controller`` (node ``ehss_controller`` in ``/ehss``).

Thin wrapper around ``ehss_controller.laws`` (the same jitted ``control_step`` the batch simulator runs):

- subscribes ``plant_state``; answers every state with exactly one ``valve_command`` carrying its step (a
  republished state, same step and time, gets the same command again without advancing the law);
  publishes ``reference`` and ``controller_state`` for the same step. The reference is evaluated at the
  plant time ``PlantState.time``, so the node behaves the same in lockstep (sim time) and realtime.
- parameter ``controller`` (backstepping | smc | pid | backstepping_dt) swaps the law at run time
  without a jump in u (``laws.bumpless_init``: the new law starts from the present output and state).
- every gain is a declared parameter ``<law>.<gain>`` with range and description from ``laws.GAIN_TABLE``;
  settable at run time (a change of the active law's gain is also applied bumplessly) and from a YAML
  params file (config/controller.yaml); invalid values are refused with a reason and the old value kept.
- service ``ehss_controller/reset`` (std_srvs/Trigger) clears adaptive estimates and integrators.
"""
from __future__ import annotations

import math
import sys

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from ehss_msgs.msg import ControllerState, PlantState, Reference, ValveCommand

from . import laws
from .laws.common import C_E1, C_E2, C_E3, N_UMAX
from .reference import DEFAULT_REFERENCE, ReferenceSpec, evaluate_one

NODE_PARAMS = {
    # name: (default, description, range or None)
    'controller': ('backstepping', 'active control law: backstepping | smc | pid | backstepping_dt'
                   ' (bumpless swap at run time)', None),
    'reference': (str(DEFAULT_REFERENCE), 'reference profile spec, e.g. step:0.2, step:0.3, sine:0.05,1, '
                  'multisine:0.05, chirp:0.05,0.1,2,20, smooth_step:0.2,0.5, csv:/path.csv', None),
    'current_limit': (laws.DEFAULT_CURRENT_LIMIT,
                      'controller current limit |u| <= current_limit [A] (0 = off)', (0.0, 10.0)),
    'bumpless_tau': (0.05, 'decay time constant of the bumpless-transfer offset after a law swap [s]',
                     (0.0, 100.0)),
    'dt': (0.001, 'control period used when plant time does not advance between states [s]', (1e-6, 1.0)),
}


def _gain_param(law: str, name: str) -> str:
    return f'{law}.{name}'


class ControllerNode(Node):
    """Answers each PlantState with one ValveCommand computed by ``laws.control_step``."""

    def __init__(self, **kwargs) -> None:
        super().__init__('ehss_controller', namespace=kwargs.pop('namespace', '/ehss'), **kwargs)
        for name, (default, desc, rng) in NODE_PARAMS.items():
            d = ParameterDescriptor(description=desc)
            if rng is not None:
                d.floating_point_range = [FloatingPointRange(from_value=rng[0], to_value=rng[1], step=0.0)]
            self.declare_parameter(name, default, d)
        self.declare_parameter('qos_reliability', 'reliable', ParameterDescriptor(
            description='QoS reliability of plant_state / valve_command / reference / controller_state:'
                        ' reliable | best_effort',
            read_only=True))
        self.declare_parameter('qos_depth', 1000, ParameterDescriptor(
            description='QoS history depth of valve_command / reference / controller_state and the '
                        'plant_state subscription (1000 = 1 s at 1 kHz)', read_only=True,
            integer_range=[IntegerRange(from_value=1, to_value=10000, step=1)]))
        self._gains: dict[str, np.ndarray] = {}
        for law, specs in laws.GAIN_TABLE.items():
            for g in specs:
                d = ParameterDescriptor(description=f'{g.description} [{g.unit}]')
                if g.integer:
                    d.integer_range = [IntegerRange(from_value=int(g.lo), to_value=int(g.hi), step=1)]
                    self.declare_parameter(_gain_param(law, g.name), int(g.default), d)
                else:
                    d.floating_point_range = [FloatingPointRange(from_value=g.lo, to_value=g.hi, step=0.0)]
                    self.declare_parameter(_gain_param(law, g.name), float(g.default), d)
            self._gains[law] = np.array([float(self.get_parameter(_gain_param(law, g.name)).value)
                                         for g in specs])
            for g, v in zip(specs, self._gains[law], strict=True):
                reason = laws.check_gain(law, g.name, v)
                if reason:
                    raise ValueError(f'params file: {reason}')

        law = self.get_parameter('controller').value
        if law not in laws.LAW_IDS:
            raise ValueError(f'unknown controller {law!r}; expected one of {sorted(laws.LAW_IDS)}')
        self._law = law
        self._pending_law: str | None = None
        self._gain_changed = False   # a gain of the active law changed: re-init bumplessly
        self._spec = ReferenceSpec.parse(self.get_parameter('reference').value)
        evaluate_one(self._spec, 0.0)  # fail at start-up, not in the first callback, on a bad CSV
        self._nominal = laws.nominal_vector(current_limit=float(self.get_parameter('current_limit').value))
        self._cstate = {name: laws.init_cstate() for name in laws.LAW_IDS}
        self._u_last = 0.0
        self._dt_fallback = float(self.get_parameter('dt').value)
        self._bumpless_tau = float(self.get_parameter('bumpless_tau').value)
        self._last_time: float | None = None
        self._last_cmd: ValveCommand | None = None
        self._meas = np.zeros(3)
        self._ref = np.zeros(4)
        self.answered = 0
        self.bad_states = 0  # plant states not fed to the law (non-finite input or output)

        self.add_on_set_parameters_callback(self._on_set_parameters)
        rel = ReliabilityPolicy.RELIABLE if self.get_parameter('qos_reliability').value == 'reliable' \
            else ReliabilityPolicy.BEST_EFFORT
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(self.get_parameter('qos_depth').value),
                         reliability=rel)
        self.pub_cmd = self.create_publisher(ValveCommand, 'valve_command', qos)
        # same depth as the command stream: a recorder starved for a few ms must not lose samples
        self.pub_ref = self.create_publisher(Reference, 'reference', qos)
        self.pub_state = self.create_publisher(ControllerState, 'controller_state', qos)
        self.sub_state = self.create_subscription(PlantState, 'plant_state', self._on_plant_state, qos)
        self.srv_reset = self.create_service(Trigger, 'ehss_controller/reset', self._on_reset)
        self.get_logger().info(f'controller {self._law}, reference {self._spec}, '
                               f'current limit {self._nominal[N_UMAX]:g} A')

    # ---- parameters ---------------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate every change first (all-or-nothing), then apply."""
        updates: list[tuple[str, object]] = []
        for p in params:
            name, value = p.name, p.value
            if name == 'controller':
                if value not in laws.LAW_IDS:
                    return SetParametersResult(successful=False, reason=(
                        f'unknown controller {value!r}; expected one of {sorted(laws.LAW_IDS)}'))
            elif name == 'reference':
                try:
                    evaluate_one(ReferenceSpec.parse(str(value)), 0.0)   # also loads a CSV file
                except (ValueError, OSError) as exc:
                    return SetParametersResult(successful=False, reason=f'bad reference: {exc}')
            elif '.' in name and name.split('.', 1)[0] in laws.GAIN_TABLE:
                law, gname = name.split('.', 1)
                if not isinstance(value, int | float) or isinstance(value, bool):
                    return SetParametersResult(successful=False, reason=f'{name} must be a number')
                reason = laws.check_gain(law, gname, float(value))
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
            elif name in NODE_PARAMS and NODE_PARAMS[name][2] is not None:
                lo, hi = NODE_PARAMS[name][2]
                if not isinstance(value, int | float) or not (lo <= float(value) <= hi) or \
                        not math.isfinite(float(value)):
                    return SetParametersResult(successful=False,
                                               reason=f'{name}={value!r} outside [{lo}, {hi}]')
            updates.append((name, value))
        for name, value in updates:
            if name == 'controller':
                if value != self._law:
                    self._pending_law = str(value)
            elif name == 'reference':
                self._spec = ReferenceSpec.parse(str(value))
            elif name == 'current_limit':
                self._nominal[N_UMAX] = float(value)
            elif name == 'dt':
                self._dt_fallback = float(value)
            elif name == 'bumpless_tau':
                self._bumpless_tau = float(value)
            elif '.' in name and name.split('.', 1)[0] in laws.GAIN_TABLE:
                law, gname = name.split('.', 1)
                self._gains[law][laws.gain_names(law).index(gname)] = float(value)
                if law == self._law:
                    self._gain_changed = True
        return SetParametersResult(successful=True)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        for cs in self._cstate.values():
            laws.reset_cstate(cs)
        self._last_time = None
        self._last_cmd = None
        response.success = True
        response.message = f'cleared adaptive estimates and integrators (active law {self._law})'
        return response

    # ---- control ----------------------------------------------------------------------------------
    def _hold(self, msg: PlantState, why: str) -> None:
        """Bad input: answer step ``msg.step`` with the last output; the law does not advance."""
        self.bad_states += 1
        if self.bad_states <= 5 or self.bad_states % 1000 == 0:
            self.get_logger().warning(f'step {msg.step}: {why}; holding u = {self._u_last:.6g} A '
                                      f'(#{self.bad_states})')
        cmd = ValveCommand()
        cmd.header.stamp = msg.header.stamp
        cmd.step = msg.step
        cmd.current = float(self._u_last)
        self.pub_cmd.publish(cmd)

    def _on_plant_state(self, msg: PlantState) -> None:
        t = float(msg.time)
        last = self._last_cmd
        if last is not None and msg.step == last.step and t == self._last_time:
            # a republished state (lockstep timeout): answer it again with the same command, the law
            # must not advance twice on one step
            self.pub_cmd.publish(last)
            return
        if not all(math.isfinite(v) for v in (t, msg.position, msg.velocity, msg.load_pressure)):
            self._hold(msg, 'non-finite measurement')  # would turn the adaptive state NaN for good
            return
        dt = self._dt_fallback
        if self._last_time is not None and 0.0 < t - self._last_time <= 1.0:
            dt = t - self._last_time
        self._last_time = t
        self._meas[0] = msg.position
        self._meas[1] = msg.velocity
        self._meas[2] = msg.load_pressure
        r, r1, r2, r3 = evaluate_one(self._spec, t)
        self._ref[0], self._ref[1], self._ref[2], self._ref[3] = r, r1, r2, r3
        if self._pending_law is not None:
            new = self._pending_law
            self._pending_law = None
            laws.bumpless_init(laws.LAW_IDS[new], self._meas, self._ref, self._gains[new], self._cstate[new],
                               self._nominal, self._u_last, self._bumpless_tau)
            self.get_logger().info(
                f'switched {self._law} -> {new} at step {msg.step} (u = {self._u_last:.6g} A)')
            self._law = new
            self._gain_changed = False
        elif self._gain_changed:
            self._gain_changed = False
            laws.bumpless_init(laws.LAW_IDS[self._law], self._meas, self._ref, self._gains[self._law],
                               self._cstate[self._law], self._nominal, self._u_last, self._bumpless_tau)
        cs = self._cstate[self._law]
        saved = cs.copy()
        u, u_unl = laws.control_step(laws.LAW_IDS[self._law], self._meas, self._ref, self._gains[self._law],
                                     cs, self._nominal, dt)
        if not (math.isfinite(u) and np.isfinite(cs).all()):  # e.g. a huge measurement overflowed
            cs[:] = saved
            self._hold(msg, 'law output or state not finite')
            return
        self._u_last = u

        cmd = ValveCommand()
        cmd.header.stamp = msg.header.stamp
        cmd.step = msg.step
        cmd.current = float(u)
        self.pub_cmd.publish(cmd)
        self._last_cmd = cmd
        self.answered += 1

        ref = Reference()
        ref.header.stamp = msg.header.stamp
        ref.step = msg.step
        ref.r, ref.r_dot, ref.r_ddot, ref.r_dddot = r, r1, r2, r3
        ref.profile = self._spec.name
        self.pub_ref.publish(ref)

        st = ControllerState()
        st.header.stamp = msg.header.stamp
        st.step = msg.step
        st.controller = self._law
        st.e1, st.e2, st.e3 = float(cs[C_E1]), float(cs[C_E2]), float(cs[C_E3])
        st.output = float(u)
        st.output_unlimited = float(u_unl)
        st.saturated = bool(u != u_unl)
        names, values = laws.estimates(self._law, cs)
        st.estimate_names = list(names)
        st.estimates = [float(v) for v in values]
        self.pub_state.publish(st)


def main(argv: list[str] | None = None) -> int:
    """Start the node (``ros2 run ehss_controller controller [--ros-args ...]``)."""
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    rclpy.init(args=argv if argv is not None else sys.argv)
    node = None
    try:
        try:
            node = ControllerNode()
        except (ValueError, OSError, ParameterException) as exc:  # bad start-up parameters: say why
            print(f'ehss_controller: {exc}', file=sys.stderr, flush=True)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # a callback interrupted by SIGINT/SIGTERM publishes on a dead context
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
