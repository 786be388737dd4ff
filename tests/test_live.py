"""The live view over real processes: a realtime plant and a controller node, the installed bridge
(``lib/ehss_live/bridge``), and clients speaking the Foxglove WebSocket protocol to it.

- a Python client (``websockets``) sees the advertised channels with their ros2msg schemas, subscribes
  to joint_states and decodes the CDR it receives with rosbags' deserializer, from the schema text the
  server gave it (an independent reader: it rejects untrimmed bytes);
- the steering services change the controller (checked through its parameter service) and pass the
  node's refusal reasons on;
- the dashboard page in Debian's chromium (playwright): points arrive while the lab runs, the swap
  button changes the controller, a bad request shows the refusal (tests/browser.py installs chromium
  when it is missing, or fails saying why).
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import pytest

from rosutil import MODULE_LIFETIME, ROOT, ManagedProcess, call_service, ros_env, start_executable

pytestmark = pytest.mark.ros

NS = '/ehss'
RATE = 50.0


def _wait_output(proc, pattern: str, timeout: float) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        out = proc.output()
        for line in out.splitlines():
            if line.startswith(pattern):
                return line
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    raise AssertionError(f'no {pattern!r} line from the process:\n{proc.output()}')


@pytest.fixture(scope='module')
def rig():
    """Realtime plant + PID controller + bridge (ephemeral ports); yields the bridge's URLs."""
    plant = start_executable('ehss_plant', 'plant', [
        '--ros-args', '-p', 'mode:=realtime', '-p', 'watchdog_timeout:=0.5',
        '-p', 'diagnostics_period:=0.5'], lifetime=MODULE_LIFETIME)
    ctrl = start_executable('ehss_controller', 'controller', ['--ros-args', '-p', 'controller:=pid'],
                            lifetime=MODULE_LIFETIME)
    # the user's command (tools/ehss live), which starts the installed bridge at a lower priority
    bridge = ManagedProcess([str(ROOT / 'tools' / 'ehss'), 'live', '--port', '0', '--http-port', '0',
                             '--rate', str(RATE)], ros_env(), Path(os.environ['ROS_LOG_DIR']) / 'live.log',
                            lifetime=MODULE_LIFETIME)
    try:
        urls = json.loads(_wait_output(bridge, '{"live"', 30.0))['live']
        yield {'ws': urls['ws'], 'dashboard': urls['dashboard'], 'bridge': bridge, 'plant': plant,
               'controller': ctrl}
    finally:
        bridge.stop()
        ctrl.stop()
        plant.stop()


def _client(rig):
    from ehss_live.client import FoxgloveClient

    return FoxgloveClient(rig['ws'])


def _rosbags_decoder(schema_name: str, schema_text: str):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(schema_text, schema_name))
    return lambda data: store.deserialize_cdr(data, schema_name)


def _get_params(ros_context, node_name: str, names: list[str]) -> list:
    import rclpy
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    context, executor = ros_context
    node = rclpy.create_node(f'test_live_params_{os.getpid()}', context=context)
    executor.add_node(node)
    cli = node.create_client(GetParameters, f'{NS}/{node_name}/get_parameters')
    res = call_service(executor, cli, GetParameters.Request(names=names), timeout=20)
    return [parameter_value_to_python(v) for v in res.values]


def test_channels_advertise_ros2msg_schemas_and_joint_states_decode_with_rosbags(rig):
    from ehss_record.bag import message_definition

    topics = {f'{NS}/plant_state': 'ehss_msgs/msg/PlantState',
              f'{NS}/joint_states': 'sensor_msgs/msg/JointState',
              f'{NS}/valve_command': 'ehss_msgs/msg/ValveCommand',
              f'{NS}/reference': 'ehss_msgs/msg/Reference',
              f'{NS}/controller_state': 'ehss_msgs/msg/ControllerState',
              '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
    with _client(rig) as c:
        chans = c.wait_channels([*topics, f'{NS}/live/loop'], timeout=90.0)
        assert set(chans) == {*topics, f'{NS}/live/loop'}, sorted(ch['topic'] for ch in c.channels.values())
        assert c.server_info['name'].startswith('ehss-hil live')
        for topic, tname in topics.items():
            ch = chans[topic]
            assert (ch['encoding'], ch['schemaEncoding'], ch['schemaName']) == ('cdr', 'ros2msg', tname)
            assert ch['schema'] == message_definition(tname)   # the .msg text with its dependencies
        assert chans[f'{NS}/live/loop']['encoding'] == 'json'

        js = chans[f'{NS}/joint_states']
        decode = _rosbags_decoder(js['schemaName'], js['schema'])
        c.subscribe([js['id']])
        got = [m for m in c.messages(3.0) if m.topic == f'{NS}/joint_states']
    assert len(got) >= 5, len(got)
    # decimated: the plant publishes 1,000 a second, the channel forwards at most RATE a second
    assert len(got) <= RATE * 3.0 * 1.5 + 5, len(got)
    stamps = []
    for m in got:
        msg = decode(m.data)           # rosbags refuses a payload longer than the message
        assert list(msg.name) == ['piston']
        assert len(msg.position) == len(msg.velocity) == len(msg.effort) == 1
        assert all(math.isfinite(v) for v in (*msg.position, *msg.velocity, *msg.effort))
        stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
        assert m.log_time > 1.6e18    # receive time on the system clock [ns]
    assert stamps == sorted(stamps) and stamps[-1] > stamps[0]


def test_loop_channel_carries_the_plant_counters_and_the_controller(rig):
    with _client(rig) as c:
        ch = c.wait_channels([f'{NS}/live/loop'], 30.0)[f'{NS}/live/loop']
        c.subscribe([ch['id']])
        msgs = [json.loads(m.data) for m in c.messages(2.5)]
    with_ticks = [m for m in msgs if 'ticks' in m]
    assert with_ticks, msgs
    last = with_ticks[-1]
    assert last['mode'] == 'realtime' and last['ticks'] > 0
    assert 0.0 <= last['on_time_fraction'] <= 1.0
    # the plant's accounting: every ended tick is on time, late or missing
    assert last['on_time_commands'] + last['late_commands'] + last['missing_commands'] == \
        pytest.approx(last['ticks'], abs=1)
    assert last['controller'] == 'pid'
    assert last['current_limit'] > 0 and last['current_limit_low'] == -last['current_limit']


def test_services_swap_the_controller_and_pass_refusals_on(rig, ros_context):
    from ehss_live.client import ServiceFailure

    with _client(rig) as c:
        res = c.call_service(f'{NS}/live/set_parameter', {'name': 'controller', 'value': 'smc'})
        assert res == {'node': f'{NS}/ehss_controller', 'name': 'controller', 'value': 'smc'}
        assert _get_params(ros_context, 'ehss_controller', ['controller']) == ['smc']
        refusals = {
            ('controller', 'warp_drive'): "unknown controller 'warp_drive'",
            ('current_limit', 50): 'out of range',                 # the parameter's declared range
            ('reference', 'zigzag:1'): 'bad reference',            # the set-parameters callback
            ('current_limit', 'high'): 'is a double parameter',    # the bridge's type check
            ('no_such_parameter', 1): 'not declared',
        }
        for (name, value), reason in refusals.items():
            with pytest.raises(ServiceFailure, match='Refused') as exc:
                c.call_service(f'{NS}/live/set_parameter', {'name': name, 'value': value})
            assert reason in str(exc.value), str(exc.value)
        with pytest.raises(ServiceFailure, match='is not available'):
            c.call_service(f'{NS}/live/set_parameter', {'node': 'nobody', 'name': 'x', 'value': 1})
        assert _get_params(ros_context, 'ehss_controller', ['controller', 'current_limit'])[0] == 'smc'
        res = c.call_service(f'{NS}/live/reset', {})
        assert set(res) == {'plant', 'controller'} and 'cleared' in res['controller']
        res = c.call_service(f'{NS}/live/set_parameter', {'name': 'controller', 'value': 'pid'})
        assert res['value'] == 'pid'


def test_bridge_refuses_a_non_loopback_host_and_bad_rates():
    for args, reason in ((['-p', 'host:=0.0.0.0'], 'not a loopback address'),
                         (['-p', 'rates:=plant_state=fast'], "rate 'fast' is not a number")):
        proc = start_executable('ehss_live', 'bridge', ['--ros-args', '-p', 'port:=0', '-p', 'http_port:=0',
                                                        *args], lifetime=30.0)
        rc = proc.wait(20.0)
        out = proc.output()
        proc.stop()
        assert rc == 2, out
        assert reason in out and 'Traceback' not in out, out


def test_dashboard_in_chromium_plots_swaps_and_shows_refusals(rig, ros_context, tmp_path):
    from browser import chromium_page

    shot = Path(os.environ.get('EHSS_LIVE_SCREENSHOT', tmp_path / 'dashboard.png'))
    with chromium_page() as page:
        page.goto(rig['dashboard'])
        page.wait_for_function('window.ehssLive && window.ehssLive.points > 20', timeout=60_000)
        before = page.evaluate('window.ehssLive.points')
        page.wait_for_function(f'window.ehssLive.points > {before + 20}', timeout=30_000)
        page.wait_for_function("document.getElementById('c-ticks').textContent !== '–'", timeout=30_000)
        # the controller's name arrives with the bridge's read of its parameters, which may come after
        # the plant's first counters: wait for it (fails if it never shows 'pid')
        page.wait_for_function("document.getElementById('c-controller').textContent !== '–'",
                               timeout=30_000)
        assert page.inner_text('#c-controller') == 'pid'

        page.fill('#law', 'smc')
        page.click('#swap')
        page.wait_for_selector('#message.ok', timeout=15_000)
        assert _get_params(ros_context, 'ehss_controller', ['controller']) == ['smc']
        page.wait_for_function("document.getElementById('c-controller').textContent === 'smc'",
                               timeout=15_000)

        page.fill('#law', 'warp_drive')
        page.click('#swap')
        page.wait_for_selector('#message.refused', timeout=15_000)
        assert "unknown controller 'warp_drive'" in page.inner_text('#message')
        page.fill('#limit', '50')
        page.click('#set-limit')
        page.wait_for_function("document.getElementById('message').textContent.includes('out of range')",
                               timeout=15_000)
        assert _get_params(ros_context, 'ehss_controller', ['controller']) == ['smc']
        # the plots still receive points after the requests
        n = page.evaluate('window.ehssLive.points')
        page.wait_for_function(f'window.ehssLive.points > {n + 20}', timeout=30_000)
        shot.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000


def test_cdr_reader_of_the_page_matches_rosbags(rig):
    """The page's own CDR reader (cdr.js, run in chromium) decodes a PlantState as rosbags does."""
    from browser import chromium_page

    with _client(rig) as c:
        ch = c.wait_channels([f'{NS}/plant_state'], 30.0)[f'{NS}/plant_state']
        c.subscribe([ch['id']])
        data = next(m.data for m in c.messages(5.0) if m.topic == f'{NS}/plant_state')
    ref = _rosbags_decoder(ch['schemaName'], ch['schema'])(data)
    with chromium_page() as page:
        page.goto(rig['dashboard'])                # the page loads cdr.js (window.EhssCdr)
        page.wait_for_function('window.EhssCdr !== undefined', timeout=30_000)
        got = page.evaluate('([n, s, b]) => EhssCdr.makeDecoder(n, s)(new Uint8Array(b))',
                            [ch['schemaName'], ch['schema'], list(data)])
    for f in ('step', 'time', 'position', 'velocity', 'load_pressure', 'current', 'true_position',
              'bulk_modulus', 'valve_closed_by_watchdog'):
        assert got[f] == getattr(ref, f), f
    assert got['header']['stamp'] == {'sec': ref.header.stamp.sec, 'nanosec': ref.header.stamp.nanosec}
