"""In-process rig: a plant and a controller node composed inside the evaluator's own process.

``InProcessRig`` is a drop-in for :class:`ehss_tuner.hil.Rig` in :class:`~ehss_tuner.hil.HilEvaluator`
(``in_process=True``; the tuner's ``hil_rig`` parameter, ``tools/ehss tune --evaluator hil --in-process``).
It holds an ``ehss_controller.rig.ComposedRig``: the real ``PlantNode`` and ``ControllerNode`` with their
parameter tables and set-parameters callbacks, their sessions and kernels, stepped by the composed loop in
the calling thread with no DDS between them (as ros2_control's controller manager runs hardware and
controllers in one loop). A lockstep episode is therefore the two-process rig's episode bit for bit, minus
the transport: what is left is the nodes' per-tick Python work (about 12 us a step here), so HIL tuning
runs several times faster than over DDS. Nothing is published during an episode; a recorded episode is
written to its bag straight from the loop.

The plant is the episode spec's (``EpisodeSpec.resolved_plant()``), in ``mode: lockstep``; the nodes live in
their own namespace (default ``/ehss_tuner_in_process``) so they never meet a running rig's topics. Their
services exist but nothing spins them: the rig is private to the evaluator and destroyed by :meth:`close`.
The GIL serialises Python work, so one in-process rig uses about one core; more of them do not run faster.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np
from rclpy.parameter import Parameter

from .episodes import Cancelled, EpisodeError, EpisodeSpec
from .rigs import EpisodePlan, RigError, RigProgress, normalise_namespace, open_episode_bag

__all__ = ['InProcessRig', 'DEFAULT_NAMESPACE']

#: namespace of an in-process rig's nodes (apart from every rig started as processes)
DEFAULT_NAMESPACE = '/ehss_tuner_in_process'


def _plant_overrides(spec: EpisodeSpec) -> list[Parameter]:
    from ehss_plant.param_specs import values_from_params
    values = values_from_params(spec.resolved_plant())
    lab = {'mode': 'lockstep', 'paused': True, 'autostart': False, 'publish_clock': False}
    return [Parameter(k, value=v) for k, v in {**values, **lab}.items()]


class InProcessRig:
    """A composed plant + controller in this process, with the interface of :class:`~ehss_tuner.hil.Rig`."""

    def __init__(self, spec: EpisodeSpec, namespace: str = DEFAULT_NAMESPACE, *, context=None,
                 cancel: Callable[[], bool] | None = None) -> None:
        from ehss_controller.rig import ComposedRig
        self.ns = normalise_namespace(namespace) or DEFAULT_NAMESPACE
        self.name = f'{self.ns} (in process)'
        self.cancel = cancel or (lambda: False)
        try:
            self.rig = ComposedRig(context, namespace=self.ns, plant_overrides=_plant_overrides(spec))
        except Exception as exc:  # noqa: BLE001 - a plant the node refuses is the request's fault
            raise EpisodeError(f'in-process rig: {exc}') from exc
        self.progress = RigProgress(self.name)
        self.snapshot: dict | None = None
        self.evaluations = 0

    # ----------------------------------------------------------------- the Rig interface
    def not_ready(self, timeout: float = 0.0, startup: float = 0.0) -> str:
        """'' : the nodes are in this process (their kernels are loaded by the first episode)."""
        return ''

    def available(self, timeout: float = 0.0, startup: float = 0.0) -> bool:
        return True

    def alive(self, timeout: float = 0.0) -> bool:
        return True

    def plant_parameters(self) -> dict:
        """The plant node's parameters (name -> value)."""
        from ehss_plant.param_specs import PLANT_NAMES
        p = self.rig.plant
        return {n: p.get_parameter(n).value for n in (*PLANT_NAMES, 'mode', 'paused', 'max_steps')}

    def controller_law(self) -> str:
        return str(self.rig.controller.get_parameter('controller').value)

    def take_snapshot(self, laws_used: Sequence[str]) -> None:
        """Nothing to keep: the nodes are private to this evaluator and destroyed by :meth:`close`."""
        self.snapshot = {}

    def restore(self) -> str:
        return ''

    def run_episode(self, spec: EpisodeSpec, names: Sequence[str], gains: Sequence[float], *,
                    seed: int | None = None, record_path: str = '', max_steps: int | None = None) -> dict:
        """One lockstep episode of ``gains`` (values of ``names``): metrics + ``steps``, ``wall_time``; the
        same fields as :meth:`ehss_tuner.hil.Rig.run_episode` (``lockstep_s`` is the loop's wall time)."""
        if self.cancel():
            raise Cancelled('cancelled')
        t_wall = time.perf_counter()
        pp = self.plant_parameters()
        ep = EpisodePlan.of(spec, names, gains, float(pp['dt']), seed, max_steps)
        bag = open_episode_bag(record_path, self.ns, pp, ep.seed) if record_path else None
        error = ''
        try:
            self._configure(ep.controller_params)
            self.progress.state, self.progress.step, self.progress.steps = 'running', 0, ep.n
            sink = None
            if bag is not None:
                writer, topics = bag
                wanted = set(topics.values())

                def sink(topic: str, data: bytes, t_ns: int) -> None:
                    if topic in wanted:
                        writer.write(topic, data, t_ns)
            t0 = time.monotonic()
            col = self.rig.run_episode(ep.n, seed_offset=ep.seed, sink=sink)
            t1 = time.monotonic()
        finally:
            if bag is not None:
                try:
                    bag[0].close()
                except Exception as exc:  # noqa: BLE001 - reported below, never raised from a finally
                    error = f'{type(exc).__name__}: {exc}'
            self.progress.state = 'idle'
        if error:
            raise EpisodeError(f'writing the bag failed: {error}')
        if not np.all(np.isfinite(col['u'])):
            raise RigError(f'{self.name}: a command of the episode is not finite')
        out = ep.score(col['position'], col['u'])
        out.update(steps=ep.n, wall_time=time.perf_counter() - t_wall, record_path=record_path, rig=self.name,
                   lockstep_s=t1 - t0, collect_cpu_s=0.0)
        self.evaluations += 1
        self.progress.episodes += 1
        self.progress.step = ep.n
        return out

    def _configure(self, params: dict) -> None:
        """Set the controller's law, reference and gains in one all-or-nothing call (its own checks)."""
        try:
            self.rig.set_controller(params)
        except ValueError as exc:
            raise EpisodeError(str(exc)) from None

    def close(self) -> None:
        """Destroy the nodes."""
        self.rig.destroy_node()

