"""Composed rig: the plant and controller nodes in one process (``ros2 run ehss_controller rig``).

As ros2_control's controller manager runs hardware and controllers in one loop, the plant's loop calls the
controller directly each tick instead of exchanging ``plant_state`` / ``valve_command`` over DDS: no
transport, no second process to wake, so every answer is on time. Both nodes keep their names, parameters,
services and topics (``plant_state``, ``joint_states``, ``/clock``, ``valve_command``, ``reference``,
``controller_state`` are still published, so a recorder, the live view or a HIL evaluator see a rig like
the two-process one), and the same sessions and kernels run, so a lockstep episode gives bit for bit the
states and commands of the two-process rig.

Separate processes over DDS stay the default HIL shape (they exercise the transport a real rig has);
this is for the tightest loop: ``tools/ehss demo --composed`` and the tuner's HIL evaluator.

Two ways to use it:

- as a process: ``ros2 run ehss_controller rig --ros-args -p mode:=lockstep ...`` takes the plant's and
  the controller's parameters (``-p name:=v`` reaches every node that declares ``name``; ``-p
  ehss_controller:current_limit:=0.005`` or a params file scoped ``/**/ehss_controller`` reaches one);
  services and topics are the two nodes'. Prints both nodes' shutdown summaries.
- in process (the tuner's HIL evaluator): ``ComposedRig(context, namespace, plant_overrides,
  controller_overrides).run_episode(n_steps, seed_offset=..., law=..., gains=..., reference=...)``
  runs one lockstep episode without any DDS in the loop and returns the states and commands as arrays;
  ``sink(topic, cdr_bytes, log_time_ns)`` receives every message of the episode (e.g. to write a bag),
  and ``publish=True`` also publishes them on the topics.
"""
from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from rclpy.parameter import Parameter

from ehss_common import wire
from ehss_common.node_main import print_summary, run_node
from ehss_plant.plant_node import PlantNode

from .controller_node import ControllerNode
from .session import ANSWERED

Sink = Callable[[str, bytes, int], None]


class ComposedRig:
    """A PlantNode and a ControllerNode in one process, the controller called by the plant's loop."""

    def __init__(self, context=None, namespace: str = '/ehss', plant_overrides: Sequence[Parameter] = (),
                 controller_overrides: Sequence[Parameter] = ()) -> None:
        kw = {} if context is None else {'context': context}
        self.plant = PlantNode(composed=True, namespace=namespace, parameter_overrides=list(plant_overrides),
                               **kw)
        try:
            self.controller = ControllerNode(composed=True, namespace=namespace,
                                             parameter_overrides=list(controller_overrides), **kw)
        except BaseException:
            self.plant.destroy_node()
            raise
        self.plant.attach_controller(self.controller.answer, services=self.controller.services)
        self.nodes = (self.plant, self.controller)
        self.context = self.plant.context
        self._stack: contextlib.ExitStack | None = None

    # ------------------------------------------------------------------ as a process
    def run(self, executor) -> None:
        """Both nodes on ``executor``; the plant's loop (realtime or lockstep) drives the controller."""
        for n in self.nodes:
            if n not in executor.get_nodes():
                executor.add_node(n)
        with contextlib.ExitStack() as stack:
            self.controller.enter_loop(stack)
            self.controller.prepare()
            c = self.controller
            self.plant.ready_hooks.append(lambda: c.pub_ready.publish(c._ready_msg))
            self.plant.run(executor)

    def summaries(self) -> None:
        print_summary('ehss_plant', self.plant.summary(), self.plant.summary_path or None)
        print_summary('ehss_controller', self.controller.summary())

    def destroy_node(self) -> None:
        if self._stack is not None:
            self._stack.close()
            self._stack = None
        for n in self.nodes:
            n.destroy_node()

    # ------------------------------------------------------------------ in process (HIL evaluator)
    def open(self) -> None:
        """Warm up both nodes and hold the raw publishers (``run_episode`` does this on first use)."""
        if self._stack is None:
            stack = contextlib.ExitStack()
            self.plant._enter_publishers(stack)
            self.controller.enter_loop(stack)
            self.plant.warm_up()
            self.controller.prepare()
            self._stack = stack

    def run_episode(self, n_steps: int, *, seed_offset: int = 0, law: str | None = None,
                    gains: Mapping[str, float] | None = None, reference: str | None = None,
                    publish: bool = False, sink: Sink | None = None) -> dict[str, np.ndarray]:
        """One lockstep episode of ``n_steps`` ticks from a reset, in this thread, no DDS in the loop.

        ``law`` / ``gains`` (names of that law's gains) / ``reference`` are set as the controller's
        parameters first (validated; ``ValueError`` with the reason). Returns arrays over steps
        0..n_steps: ``step``, ``time`` [s], measured ``position`` [m], ``velocity``, ``load_pressure``,
        ``true_position``, the command ``u`` answering each state [A] and the reference ``r`` [m]."""
        self.open()
        self._configure(law, gains, reference)
        plant, ctl = self.plant.session, self.controller.session
        plant.reset(seed_offset)
        ctl.reset()
        n = int(n_steps)
        cols = {k: np.empty(n + 1) for k in ('time', 'position', 'velocity', 'load_pressure', 'true_position',
                                            'u', 'r')}
        emit = self._emitter(publish, sink)
        for k in range(n + 1):
            smp = plant.sample()
            sec, nsec = wire.stamp(k * plant.dt_ns)
            u = ctl.step(k, smp[1], smp[2], smp[3], smp[4])
            if emit is not None:
                emit(k, sec, nsec, smp, u)
            cols['time'][k], cols['position'][k], cols['velocity'][k] = smp[1], smp[2], smp[3]
            cols['load_pressure'][k], cols['true_position'][k] = smp[4], smp[8]
            cols['u'][k], cols['r'][k] = u, ctl.r[0]
            if k < n:
                plant.ls_published(0)
                plant.ls_command(k, u)
        return {'step': np.arange(n + 1), **cols}

    def _configure(self, law, gains, reference) -> None:
        params: dict[str, object] = {}
        if law is not None:
            params['controller'] = str(law)
        if reference is not None:
            params['reference'] = str(reference)
        target = law or self.controller.session.law
        params.update({f'{target}.{name}': v for name, v in (gains or {}).items()})
        self.set_controller(params)

    def set_controller(self, params: Mapping[str, object]) -> None:
        """Set controller parameters by full name (``controller``, ``reference``, ``<law>.<gain>``) in one
        all-or-nothing call through the node's own checks; numbers take the declared type (an integer
        gain is rounded). ``ValueError`` with the node's reason when it refuses."""
        ctl = self.controller
        msgs = []
        for name, v in params.items():
            declared = ctl.get_parameter(name).value if ctl.has_parameter(name) else None
            if isinstance(declared, int) and not isinstance(declared, bool):
                v = int(round(v))
            elif isinstance(declared, float):
                v = float(v)
            msgs.append(Parameter(name, value=v))
        if msgs:
            res = ctl.set_parameters_atomically(msgs)
            if not res.successful:
                raise ValueError(f'controller refused the episode parameters: {res.reason}')

    def _emitter(self, publish: bool, sink: Sink | None):
        if not publish and sink is None:
            return None
        p, c = self.plant, self.controller
        ns = p.get_namespace().rstrip('/')
        topics = {key: f'{ns}/{key}' for key in ('plant_state', 'joint_states', 'valve_command', 'reference',
                                                 'controller_state')}
        S = p.session.params.S

        def emit(k: int, sec: int, nsec: int, smp: tuple, u: float) -> None:
            t_ns = sec * 1_000_000_000 + nsec
            msgs = [('plant_state', wire.PLANT_STATE.pack(sec, nsec, *smp), p.pub_state)]
            if p.joint_states_due(k):
                msgs.append(('joint_states', wire.JOINT_STATE.pack(sec, nsec, smp[2], smp[3], S * smp[4]),
                             p.pub_joint))
            msgs.append(('valve_command', c.command_bytes(sec, nsec, k, u), c.pub_cmd))
            after = c._after(sec, nsec, k) if c.session.status == ANSWERED else None
            if after is not None:
                msgs += [('reference', after[0], c.pub_ref), ('controller_state', after[1], c.pub_state)]
            for key, data, pub in msgs:
                if publish:
                    pub.publish(data)
                if sink is not None:
                    sink(topics[key], data, t_ns)
        return emit


def main(argv: list[str] | None = None) -> int:
    """``ros2 run ehss_controller rig [--ros-args -p mode:=lockstep ...]``."""
    def build():
        return ComposedRig()

    def spin(rig, executor) -> None:
        rig.run(executor)

    def summary(rig):
        rig.summaries()
        return None

    def stop(rig) -> None:   # SIGINT/SIGTERM: the plant's loop ends after its present tick
        rig.plant.stop_requested = True

    return run_node('ehss_rig', build, spin=spin, summary=summary, argv=argv, on_signal=stop)


if __name__ == '__main__':
    sys.exit(main(sys.argv))

