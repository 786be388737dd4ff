"""The live bridge: ``ros2 run ehss_live bridge`` (node ``ehss_live`` in ``/ehss``).

A Foxglove WebSocket server (``foxglove-sdk``, subprotocol ``foxglove.sdk.v1``) on 127.0.0.1:8765
that forwards the rig's topics as ``ros2msg``/``cdr`` channels, a derived ``live/loop`` JSON channel
with the plant loop's counters, two services to steer the rig (``live/set_parameter``,
``live/reset``; see :mod:`ehss_live.controls`), and the dashboard page on http://127.0.0.1:8766/.

Cost to the loop: a topic is subscribed only while a viewer subscribes to its channel (no viewer: no
DDS reader at all). Each subscription is best-effort with a one-sample cache and is never spun by an
executor; the bridge takes the newest sample at the channel's rate (default 50 Hz), so a 1 kHz topic
costs Python work for 50 samples a second and a reliable publisher never waits for the bridge. The
process runs at a lower priority (``--nice``, default 10; ``--sched-idle``).

Parameters (start-up only): ``host``, ``port``, ``http_port`` (-1 = no dashboard), ``allow_remote``,
``topics``, ``rate`` [Hz], ``rates`` (``TOPIC=HZ,...``), ``plant_node``, ``controller_node``,
``discovery_period`` [s], ``service_timeout`` [s]. On start it prints one JSON line
``{"live": {"ws": ..., "dashboard": ...}}``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import queue
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ehss_common.parameters import declare
from ehss_common.params import ParamTable, Spec
from ehss_common.realtime import set_niceness
from ehss_record.bag import BagError, CdrSizer, message_class, message_definition, normalize_type

from .channels import DEFAULT_RATE_HZ, LAB_TOPICS, LOOP_CHANNEL, Decimator, default_type, parse_rates, resolve
from .controls import Controls, Refused
from .loop_status import LOOP_SCHEMA, controller_fields, loop_message, pick_plant_status


def _rates_reason(text: object) -> str | None:
    try:
        parse_rates([r for r in str(text).split(',') if r.strip()], '/')
    except ValueError as exc:
        return str(exc)
    return None


def _cross(values: Any) -> str:
    from .webserver import is_loopback

    host = str(values.get('host', '127.0.0.1'))
    if not is_loopback(host) and not values.get('allow_remote'):
        return (f'host {host!r} is not a loopback address: the live view would be reachable from the '
                'network; set allow_remote:=true (tools/ehss live --allow-remote) to do that on purpose')
    if not values.get('topics'):
        return 'topics is empty: nothing to forward'
    return ''


#: the bridge's parameters (all start-up only), declared and validated through ehss_common
PARAMS = ParamTable([
    Spec('host', '127.0.0.1', 'address the WebSocket and dashboard servers bind to (loopback unless '
                              'allow_remote)', read_only=True),
    Spec('port', 8765, 'Foxglove WebSocket port (0 = any free port)', lo=0, hi=65535, read_only=True),
    Spec('http_port', 8766, 'dashboard HTTP port (0 = any free port, -1 = no dashboard)', lo=-1, hi=65535,
         read_only=True),
    Spec('allow_remote', False, 'allow a host that is not a loopback address (exposes the rig)',
         read_only=True),
    Spec('topics', list(LAB_TOPICS), 'topics forwarded (relative names resolve in the node namespace)',
         read_only=True),
    Spec('rate', DEFAULT_RATE_HZ, 'samples per second forwarded per channel', unit='Hz', lo=0.1, hi=1000.0,
         read_only=True),
    Spec('rates', '', 'per-topic rates, TOPIC=HZ[,TOPIC=HZ...] (e.g. plant_state=200)', read_only=True,
         check=_rates_reason),
    Spec('plant_node', 'ehss_plant', 'plant node (reset service, loop diagnostics)', read_only=True),
    Spec('controller_node', 'ehss_controller', 'controller node (parameters, reset service)',
         read_only=True),
    Spec('discovery_period', 0.5, 'period of the graph check for new topics', unit='s', lo=0.05, hi=10.0,
         read_only=True),
    Spec('service_timeout', 5.0, 'how long a steering request waits for the node', unit='s', lo=0.1,
         hi=60.0, read_only=True),
], cross=_cross)


@dataclass
class Forward:
    """One forwarded topic: its Foxglove channel, rate and (while viewed) raw subscription."""

    topic: str
    type: str
    channel: Any
    decimator: Decimator
    drain: bool = False           #: take every queued sample (low-rate topics: /diagnostics)
    sub: Any = None
    forwarded: int = 0
    on_sample: Callable[[bytes, int], None] | None = field(default=None, repr=False)


class LiveBridge(Node):
    """See the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', '/ehss')
        super().__init__('ehss_live', **kwargs)
        self.cfg = declare(self, PARAMS)   # StartupError (a ValueError) with the reason
        ns = self.get_namespace()
        self.rates = parse_rates([r for r in str(self.cfg['rates']).split(',') if r.strip()], ns)
        self.wanted = {resolve(t, ns): None for t in self.cfg['topics']}
        self.plant_fqn = resolve(self.cfg['plant_node'], ns)
        self.controller_fqn = resolve(self.cfg['controller_node'], ns)
        #: a node whose subscriptions no executor spins: samples wait in a one-sample DDS cache
        self.data_node = Node('ehss_live_data', namespace=ns, context=self.context,
                              start_parameter_services=False)
        self.sizer = CdrSizer()
        self.forwards: dict[str, Forward] = {}
        self._calls: queue.Queue[tuple[Callable[[], Any], cf.Future]] = queue.Queue()
        self._param_clients: dict[str, Any] = {}
        self._ctl_params: dict[str, Any] = {}
        self._loop_last: dict[str, Any] | None = None
        self._next_discovery = 0
        self._next_param_poll = 0
        self._param_future = None
        self._make_clients()
        self._start_servers()

    # ---- configuration ---------------------------------------------------------------------------
    def rate_of(self, topic: str) -> float:
        return self.rates.get(topic, float(self.cfg['rate']))

    # ---- servers ---------------------------------------------------------------------------------
    def _start_servers(self) -> None:
        import foxglove
        from foxglove import Channel, MessageSchema, Schema, Service, ServiceSchema
        from foxglove.websocket import Capability

        ns = self.get_namespace()
        self.controls = Controls(self, ns, self.cfg['controller_node'])
        services = []
        for name, (schema, fn) in self.controls.handlers().items():
            request = MessageSchema(encoding='json', schema=Schema(
                name=schema['title'], encoding='jsonschema', data=json.dumps(schema).encode()))
            services.append(Service(resolve(name, ns), handler=self._handler(fn), schema=ServiceSchema(
                name=f'ehss_live/{name.split("/")[-1]}', request=request)))
        self.fox_context = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name=f'ehss-hil live ({ns})', host=str(self.cfg['host']), port=int(self.cfg['port']),
                capabilities=[Capability.Services], supported_encodings=['json'], services=services,
                context=self.fox_context)
        except Exception as exc:  # noqa: BLE001 - the SDK raises RuntimeError/OSError variants
            raise OSError(f'cannot start the Foxglove WebSocket server on {self.cfg["host"]}:'
                          f'{self.cfg["port"]}: {exc}') from exc
        self.loop_channel = Channel(resolve(LOOP_CHANNEL, ns), schema=LOOP_SCHEMA, context=self.fox_context)
        self._channel_cls, self._schema_cls = Channel, Schema
        self.dashboard = None
        if int(self.cfg['http_port']) >= 0:
            from .webserver import DashboardServer

            try:
                self.dashboard = DashboardServer(str(self.cfg['host']), int(self.cfg['http_port']), {
                    'ws_port': self.server.port, 'namespace': ns,
                    'controller_node': self.cfg['controller_node'], 'plant_node': self.cfg['plant_node'],
                    'loop_channel': resolve(LOOP_CHANNEL, ns),
                    'rate': float(self.cfg['rate'])})
            except OSError as exc:
                self.server.stop()
                raise OSError(f'cannot start the dashboard on {self.cfg["host"]}:{self.cfg["http_port"]}: '
                              f'{exc}') from exc

    def urls(self) -> dict[str, Any]:
        host = str(self.cfg['host'])
        h = f'[{host}]' if ':' in host else host
        return {'ws': f'ws://{h}:{self.server.port}',
                'dashboard': self.dashboard.url if self.dashboard else None,
                'namespace': self.get_namespace(), 'rate_hz': float(self.cfg['rate']),
                'rates': self.rates}

    def stop(self) -> None:
        if self.dashboard is not None:
            self.dashboard.stop()
        self.server.stop()

    # ---- steering (service handlers run on the SDK's threads; ROS calls run in the main loop) ------
    def _handler(self, fn: Callable[[bytes], bytes]) -> Callable[[Any], bytes]:
        def handle(request: Any) -> bytes:
            return fn(bytes(request.payload))
        return handle

    def _in_loop(self, start: Callable[[], Any]) -> Any:
        """Run ``start`` (which returns an rclpy Future) in the ROS thread; wait for its result."""
        done: cf.Future = cf.Future()
        self._calls.put((start, done))
        try:
            return done.result(timeout=float(self.cfg['service_timeout']))
        except cf.TimeoutError:
            raise Refused(f'no answer within {self.cfg["service_timeout"]} s '
                          '(is the node running?)') from None

    def _run_calls(self) -> None:
        while True:
            try:
                start, done = self._calls.get_nowait()
            except queue.Empty:
                return
            try:
                fut = start()
            except Exception as exc:  # noqa: BLE001 - handed to the waiting request
                done.set_exception(exc)
                continue

            def finish(f: Any, done: cf.Future = done) -> None:
                exc = f.exception()
                if exc is not None:
                    done.set_exception(exc)
                else:
                    done.set_result(f.result())
            fut.add_done_callback(finish)

    def _make_clients(self) -> None:
        """The plant's and controller's clients, made at start-up in the ROS thread: a client made at a
        click and used at once can lose the answer (Fast DDS drops a response to a client the server has
        not matched within 100 ms; docs/reliability.md T4.8)."""
        from std_srvs.srv import Trigger

        from ehss_msgs.srv import ResetPlant

        self._param_client(self.plant_fqn)
        self._param_client(self.controller_fqn)
        self._service_client(ResetPlant, f'{self.plant_fqn}/reset')
        self._service_client(Trigger, f'{self.controller_fqn}/reset')

    def _param_client(self, node: str) -> Any:
        from rclpy.parameter_client import AsyncParameterClient

        if node not in self._param_clients:
            self._param_clients[node] = AsyncParameterClient(self, node)
        return self._param_clients[node]

    @staticmethod
    def _ready(client: Any, what: str) -> None:
        ready = client.services_are_ready() if hasattr(client, 'services_are_ready') else \
            client.service_is_ready()
        if not ready:
            raise Refused(f'{what} is not available (is the node running in this namespace?)')

    def parameter_type(self, node: str, name: str) -> int:
        client = self._param_client(node)
        self._ready(client, f'node {node}')
        res = self._in_loop(lambda: client.get_parameter_types([name]))
        return int(res.types[0]) if res.types else 0

    def set_parameter(self, node: str, name: str, ptype: int, value: Any) -> tuple[bool, str]:
        from rclpy.parameter import Parameter

        client = self._param_client(node)
        res = self._in_loop(lambda: client.set_parameters([Parameter(name, Parameter.Type(ptype), value)]))
        r = res.results[0]
        if r.successful and node == self.controller_fqn:
            self._ctl_params[name] = value
            self._publish_loop()
        return bool(r.successful), str(r.reason)

    def _service_client(self, srv_type: Any, name: str) -> Any:
        key = f'srv:{name}'
        if key not in self._param_clients:
            self._param_clients[key] = self.create_client(srv_type, name)
        return self._param_clients[key]

    def reset_plant(self, seed_offset: int) -> tuple[bool, str]:
        from ehss_msgs.msg import Result
        from ehss_msgs.srv import ResetPlant

        client = self._service_client(ResetPlant, f'{self.plant_fqn}/reset')
        self._ready(client, f'service {client.srv_name}')
        res = self._in_loop(lambda: client.call_async(ResetPlant.Request(scope=0, seed_offset=seed_offset)))
        ok = res.result.result == Result.RESULT_OK
        text = res.result.error_message or ('plant reset to step 0' if ok else f'result {res.result.result}')
        return ok, text

    def reset_controller(self) -> tuple[bool, str]:
        from std_srvs.srv import Trigger

        client = self._service_client(Trigger, f'{self.controller_fqn}/reset')
        self._ready(client, f'service {client.srv_name}')
        res = self._in_loop(lambda: client.call_async(Trigger.Request()))
        return bool(res.success), str(res.message)

    # ---- discovery and forwarding ----------------------------------------------------------------
    def discover(self) -> None:
        """Advertise a channel for each wanted topic that has a publisher (once per topic)."""
        graph = dict(self.get_topic_names_and_types())
        for topic in self.wanted:
            if topic in self.forwards or topic not in graph:
                continue
            if not self.count_publishers(topic):
                continue
            tname = graph[topic][0] if graph[topic] else default_type(topic)
            try:
                tname = normalize_type(tname)
                schema = message_definition(tname)
                self.sizer.plan(tname)
            except BagError as exc:
                self.get_logger().error(f'not forwarding {topic}: {exc}')
                self.wanted[topic] = 'error'
                continue
            ch = self._channel_cls(topic, schema=self._schema_cls(name=tname, encoding='ros2msg',
                                                                   data=schema.encode()),
                                   message_encoding='cdr', context=self.fox_context)
            drain = tname == 'diagnostic_msgs/msg/DiagnosticArray'
            f = Forward(topic, tname, ch, Decimator(self.rate_of(topic)), drain=drain)
            if drain:
                f.on_sample = self._on_diagnostics
            self.forwards[topic] = f
            self.get_logger().info(f'advertised {topic} ({tname}) at {f.decimator.rate_hz:g} Hz')

    def _wanted_now(self, f: Forward) -> bool:
        return f.channel.has_sinks() or (f.on_sample is not None and self.loop_channel.has_sinks())

    def _update_subscription(self, f: Forward) -> None:
        want = self._wanted_now(f)
        if want and f.sub is None:
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10 if f.drain else 1,
                             reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
            f.sub = self.data_node.create_subscription(message_class(f.type), f.topic, _never, qos, raw=True)
        elif not want and f.sub is not None:
            self.data_node.destroy_subscription(f.sub)
            f.sub = None

    def _take(self, f: Forward) -> None:
        while True:
            taken = f.sub.handle.take_message(f.sub.msg_type, True)
            if taken is None:
                return
            data, info = taken
            t_ns = int(info.get('received_timestamp') or 0) or time.time_ns()
            data = self.sizer.trim(f.type, data)
            if f.channel.has_sinks():
                f.channel.log(data, log_time=t_ns)
                f.forwarded += 1
            if f.on_sample is not None:
                f.on_sample(data, t_ns)
            if not f.drain:
                return

    def forward(self, now_ns: int) -> int:
        """Forward what is due; return nanoseconds until the next channel is due."""
        wait = 50_000_000
        for f in self.forwards.values():
            self._update_subscription(f)
            if f.sub is None:
                continue
            if f.decimator.due(now_ns):
                self._take(f)
            wait = min(wait, f.decimator.wait_ns(now_ns))
        return wait

    # ---- the loop channel ------------------------------------------------------------------------
    def _on_diagnostics(self, data: bytes, t_ns: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.serialization import deserialize_message

        arr = deserialize_message(data, DiagnosticArray)
        st = pick_plant_status([(s.name, s.hardware_id, int.from_bytes(s.level, 'little')
                                 if isinstance(s.level, bytes) else int(s.level), s.message,
                                 {kv.key: kv.value for kv in s.values}) for s in arr.status], self.plant_fqn)
        if st is None:
            return
        level, message, values = st
        self._loop_last = {'values': values, 'level': level, 'message': message, 't': t_ns * 1e-9}
        self._publish_loop()

    def _publish_loop(self) -> None:
        if not self.loop_channel.has_sinks():
            return
        if self._loop_last is None:
            msg = controller_fields(self._ctl_params)
            msg['report_time'] = time.time()
        else:
            last = self._loop_last
            msg = loop_message(last['values'], level=last['level'], message=last['message'],
                               controller=self._ctl_params, received_s=last['t'])
        self.loop_channel.log(msg)

    def poll_controller(self, now_ns: int) -> None:
        """Refresh the controller's law and current limit (1 Hz, only while the loop channel is viewed)."""
        if now_ns < self._next_param_poll or self._param_future is not None or \
                not self.loop_channel.has_sinks():
            return
        self._next_param_poll = now_ns + 1_000_000_000
        client = self._param_client(self.controller_fqn)
        if not client.services_are_ready():
            return
        names = ['controller', 'current_limit']

        def done(fut: Any) -> None:
            from rclpy.parameter import parameter_value_to_python

            self._param_future = None
            try:
                values = fut.result().values
            except Exception:  # noqa: BLE001 - the next poll tries again
                return
            got = {n: parameter_value_to_python(v) for n, v in zip(names, values, strict=False) if v.type}
            if got != {k: self._ctl_params.get(k) for k in got}:
                self._ctl_params.update(got)
                self._publish_loop()

        self._param_future = client.get_parameters(names, done)

    # ---- main loop -------------------------------------------------------------------------------
    def run(self, executor: Any) -> None:
        mono = time.monotonic_ns
        period = int(float(self.cfg['discovery_period']) * 1e9)
        while rclpy.ok(context=self.context):
            now = mono()
            if now >= self._next_discovery:
                self.discover()
                self._next_discovery = now + period
            self._run_calls()
            self.poll_controller(now)
            wait = self.forward(now)
            executor.spin_once(timeout_sec=max(0.001, min(wait * 1e-9, 0.05)))

    def stats(self) -> dict[str, Any]:
        return {t: {'type': f.type, 'rate_hz': f.decimator.rate_hz, 'forwarded': f.forwarded}
                for t, f in self.forwards.items()}


def _never(_msg: Any) -> None:  # pragma: no cover - the data node is never spun
    return None


def lower_priority(nice: int, sched_idle: bool) -> str:
    """Lower this process's priority before any thread starts (threads inherit it); say what was done."""
    done = []
    if nice > 0:
        applied, refused = set_niceness(os.getpriority(os.PRIO_PROCESS, 0) + nice)
        done += [applied] if applied else []
        done += [f'refused ({why})' for why in refused]
    if sched_idle:
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            done.append('SCHED_IDLE')
        except (OSError, AttributeError) as exc:
            done.append(f'SCHED_IDLE refused ({exc})')
    return ', '.join(done) or 'normal priority'


def _options(argv: list[str]) -> argparse.Namespace:
    from rclpy.utilities import remove_ros_args

    p = argparse.ArgumentParser(prog='ros2 run ehss_live bridge', description=__doc__.split('\n\n')[0])
    p.add_argument('--nice', type=int, default=10, help='raise the niceness by this much (default 10)')
    p.add_argument('--sched-idle', action='store_true', help='run with SCHED_IDLE (only on idle CPU time)')
    return p.parse_args(remove_ros_args(argv)[1:])


def main(argv: list[str] | None = None) -> int:
    """Start the bridge (``ros2 run ehss_live bridge [--nice N] [--ros-args ...]``)."""
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    argv = list(sys.argv if argv is None else argv)
    opts = _options(argv)
    prio = lower_priority(opts.nice, opts.sched_idle)
    rclpy.init(args=argv)
    # SIGHUP (a closed terminal, a supervisor) is a clean stop like SIGTERM: ports closed, stats printed
    signal.signal(signal.SIGHUP, lambda _s, _f: os.kill(os.getpid(), signal.SIGTERM))
    node = None
    try:
        executor = SingleThreadedExecutor()   # before "live" is said: a stop right after it finds it built
        try:
            node = LiveBridge()
        except (ValueError, OSError, ParameterException) as exc:
            print(f'ehss_live: {exc}', file=sys.stderr, flush=True)
            return 2
        except Exception as exc:  # noqa: BLE001 - any construction error is bad start-up input, said
            if not rclpy.ok():   # a stop signal while it was built
                return 0
            print(f'ehss_live: cannot start: {type(exc).__name__}: {exc}', file=sys.stderr, flush=True)
            return 2
        executor.add_node(node)
        urls = node.urls()
        print(json.dumps({'live': {**urls, 'priority': prio}}), flush=True)
        node.get_logger().info(f"Foxglove WebSocket: {urls['ws']} · dashboard: {urls['dashboard']} · {prio}")
        node.run(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # SIGINT/SIGTERM shut the context down under a spin: not an error
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            print(json.dumps({'live_stats': node.stats()}), flush=True)
            node.stop()
            node.data_node.destroy_node()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
