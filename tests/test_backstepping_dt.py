"""backstepping_dt (issue 8): adaptive backstepping that works at the card's 1 kHz zero-order hold.

Pure-model tests at 1 kHz on the paper's four references with the shipped gains
(config/backstepping_dt.yaml): smooth and off the current limit in steady state, bounded estimates (also
with parameter drift on), objective (5.1) within 2x of the best of SMC and PID (their shipped defaults and an
in-test ABC tuning of each), the pole mechanism that breaks the paper's surface at 1 kHz; then one ROS test
selecting the law through the node's ``controller`` parameter.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from ehss_controller import laws
from ehss_controller.closed_loop import paper_step_plant, simulate, simulate_batch
from ehss_controller.laws.common import PAPER_BACKSTEPPING
from ehss_controller.objective import score_traces
from ehss_controller.reference import PAPER_REFERENCES
from ehss_plant.model import PlantParams

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'ros2_ws' / 'src' / 'ehss_controller' / 'config' / 'backstepping_dt.yaml'
REFS = ('step_0.2', 'step_0.3', 'sine', 'multisine')
LIMIT = laws.DEFAULT_CURRENT_LIMIT
_CACHE: dict = {}


def shipped() -> dict[str, float]:
    doc = yaml.safe_load(CONFIG.read_text())
    params = doc['/**/ehss_controller']['ros__parameters']
    assert params['controller'] == 'backstepping_dt'
    return {k: float(v) for k, v in params['backstepping_dt'].items()}


def plant_for(ref: str, drift: bool = False) -> PlantParams:
    """The paper's experiments: d = 0.1 m/s on the 0.2 m step; ``drift``: d on, a 40 K temperature ramp
    (B -20 %, b0 -40 %) from 2 to 12 s and a +5000 N/m stiffness step at 10 s."""
    if drift:
        return PlantParams(disturbance='constant', dist_amplitude=0.1, temperature='ramp', temp_delta=40.0,
                           temp_t0=2.0, temp_tau=10.0, dkl_step=5000.0, dkl_step_time=10.0)
    return paper_step_plant() if ref == 'step_0.2' else PlantParams()


def run(law: str, gains, ref: str, drift: bool = False, duration: float = 20.0):
    key = (law, None if gains is None else tuple(sorted(dict(gains).items())), ref, drift, duration)
    if key not in _CACHE:
        tr = simulate(law, gains, plant_for(ref, drift), PAPER_REFERENCES[ref], duration=duration)
        m = {k: float(np.asarray(v).ravel()[0]) for k, v in score_traces(tr).items()}
        _CACHE[key] = (tr, m)
    return _CACHE[key]


def steady(tr) -> slice:
    return slice(int(0.75 * tr.t.size), None)


def test_registered_as_law_3_with_yaml_defaults():
    assert laws.LAW_IDS['backstepping_dt'] == 3 == laws.common.BACKSTEPPING_DT
    assert laws.law_name(3) == 'backstepping_dt'
    g = shipped()
    assert set(g) == set(laws.gain_names('backstepping_dt'))
    # GAIN_TABLE defaults are the shipped (ABC-tuned) gains
    np.testing.assert_array_equal(laws.gain_vector('backstepping_dt'), laws.gain_vector('backstepping_dt', g))
    assert laws.check_gain('backstepping_dt', 'c3', -1.0)
    assert laws.check_gain('backstepping_dt', 'anti_windup', 0.5)
    assert laws.check_gain('backstepping_dt', 'c1', float(g['c1'])) is None
    # sampled-data design rule: every error-system pole well inside the 1 kHz band (|s| T <= 0.5)
    assert max(g['c1'], g['c2'], g['c3'] + g['k_r'] / g['epsilon']) * 1e-3 <= 0.5


@pytest.mark.parametrize('ref', REFS)
def test_smooth_and_off_the_limit_in_steady_state(ref):
    tr, m = run('backstepping_dt', shipped(), ref)
    _, smc = run('smc', None, ref)
    ss = steady(tr)
    assert not tr.diverged[0]
    assert not tr.saturated[0, ss].any()
    assert np.max(np.abs(tr.u[0, ss])) < 0.5 * LIMIT
    # total variation of u per second in steady state no higher than the SMC's (5 % + 1e-6 A/s margin for
    # round-off: on the sines both carry the same feed-forward current wave)
    tv, tv_smc = m['tv_u_per_s_ss'], smc['tv_u_per_s_ss']
    assert tv <= 1.05 * tv_smc + 1e-6, (tv, tv_smc)
    # no chattering: u rarely reverses direction from one tick to the next in steady state (steps of less
    # than 1 nA -- float round-off on a constant command -- are not counted)
    du = np.diff(tr.u[0, ss])
    du = np.where(np.abs(du) > 1e-9, du, 0.0)
    flips = np.mean(np.sign(du[1:]) * np.sign(du[:-1]) < 0)
    assert flips < 0.05, flips


@pytest.mark.parametrize('ref', REFS)
def test_tracking_and_disturbance_estimate(ref):
    tr, m = run('backstepping_dt', shipped(), ref)
    idx = list(tr.estimate_names).index('d_hat')
    if ref == 'step_0.2':
        # the velocity-level d = 0.1 m/s leaves no steady error: the observer finds it
        assert tr.estimates[0, -1, idx] == pytest.approx(0.1, rel=0.02)
        assert m['steady_state_max_error'] < 1e-4
    elif ref == 'step_0.3':
        assert abs(tr.estimates[0, -1, idx]) < 0.01
        assert m['steady_state_max_error'] < 1e-4
    else:
        assert m['steady_state_max_error'] < 2e-3


@pytest.mark.parametrize('drift', [False, True])
@pytest.mark.parametrize('ref', REFS)
def test_adaptive_estimates_bounded_with_contact_load_drift_and_disturbance(ref, drift):
    g = shipped()
    tr, m = run('backstepping_dt', g, ref, drift=drift)
    names = list(tr.estimate_names)
    est = tr.estimates[0]
    assert np.all(np.isfinite(est))
    th = est[:, [names.index(n) for n in names if n.startswith('theta')]]
    d = est[:, names.index('d_hat')]
    # bounded well inside the projection box, not riding it
    assert np.max(np.abs(th)) < 0.5 * g['theta_max'], np.max(np.abs(th), axis=0)
    assert np.max(np.abs(d)) <= g['d_max']
    # still tracks, smooth and off the limit after the drift (stiffness +5000 N/m at 10 s, B -20 %, b0 -40 %)
    ss = steady(tr)
    assert not tr.saturated[0, ss].any()
    assert m['steady_state_max_error'] < 5e-3
    if drift:
        assert d[-1] == pytest.approx(0.1, rel=0.05)


def _abc_tune(law: str, ref: str, seed: int = 3) -> float:
    """Best objective of a small ABC run (colony 8, 3 cycles = 31 episodes) over GAIN_TABLE tune ranges."""
    from ehss_tuner.abc import ABC
    from ehss_tuner.episodes import EpisodeSpec
    from ehss_tuner.evaluators import ModelEvaluator
    names = [g.name for g in laws.GAIN_TABLE[law] if g.tune is not None]
    lo = [g.tune[0] for g in laws.GAIN_TABLE[law] if g.tune is not None]
    hi = [g.tune[1] for g in laws.GAIN_TABLE[law] if g.tune is not None]
    spec = EpisodeSpec(law=law, plant=plant_for(ref), reference=str(PAPER_REFERENCES[ref]))
    ev = ModelEvaluator(names, spec)
    res = ABC(lo, hi, seed=seed, colony_size=8, max_cycles=3).run(ev)
    return float(res.f)


@pytest.mark.parametrize('ref', REFS)
def test_objective_within_2x_of_best_smc_and_pid(ref):
    _, m = run('backstepping_dt', shipped(), ref)
    baselines = {'smc_default': run('smc', None, ref)[1]['objective'],
                 'pid_default': run('pid', None, ref)[1]['objective'],
                 'smc_abc': _abc_tune('smc', ref), 'pid_abc': _abc_tune('pid', ref)}
    best = min(baselines.values())
    assert m['objective'] <= 2.0 * best, (m['objective'], baselines)


@pytest.mark.parametrize('delay', [0, 1, 2])
@pytest.mark.parametrize('limit', [0.01, 0.05])
def test_command_delay_stays_off_the_limit(delay, limit):
    """What a realtime run adds: the command answering state k applied at tick k + delay. The shipped gains
    stay smooth, off the limit and within 2x of the SMC (shipped defaults) at 0-2 ticks and 10/50 mA
    (studies/study_delay.py covers the full grid against tuned SMC/PID too)."""
    plant = paper_step_plant()
    kw = dict(duration=20.0, command_delay_ticks=delay, current_limit=limit)
    tr = simulate('backstepping_dt', shipped(), plant, 'step:0.2', **kw)
    smc = simulate('smc', None, plant, 'step:0.2', **kw)
    ss = steady(tr)
    assert not tr.saturated[0, ss].any()
    assert np.max(np.abs(tr.e1[0, ss])) < 1e-4
    m, m_smc = score_traces(tr), score_traces(smc)
    assert m['tv_u_per_s_ss'][0] <= 1.05 * m_smc['tv_u_per_s_ss'][0] + 1e-6
    assert m['objective'][0] <= 2.0 * m_smc['objective'][0]


def test_paper_surface_pole_explains_1khz_failure():
    """h = 0 hides a pole at -(lambda^4 + lambda^3/2 + lambda); the ZOH loop needs |p| T < 2 (D1). With the
    paper's lambda = 13.5585 (|p| = 35054 rad/s) the boundary is 17.5 kHz: 16 kHz saturates, 18 kHz is
    smooth; at 1 kHz only lambda <~ 6.6 would be stable. backstepping_dt is smooth at 1 kHz."""
    base = dict(PAPER_BACKSTEPPING, adapt_mode=2, sign_mode=2, epsilon=0.05)
    sat = {}
    for rate in (16000, 18000):
        tr = simulate('backstepping_paper', base, paper_step_plant(), 'step:0.2', duration=1.0,
                      control_rate_hz=rate)
        sat[rate] = tr.saturated[0, tr.t > 0.5].mean()
    assert sat[16000] > 0.5 and sat[18000] < 0.05, sat
    # paper-faithful at 1 kHz (regressor normalised so its adaptation does not overflow): at the limits
    tr = simulate('backstepping_paper', dict(PAPER_BACKSTEPPING, phi_scale=1), paper_step_plant(), 'step:0.2',
                  duration=2.0)
    assert tr.saturated[0, tr.t > 1.0].mean() > 0.5
    tr = simulate('backstepping_dt', shipped(), paper_step_plant(), 'step:0.2', duration=2.0)
    assert not tr.saturated[0, tr.t > 1.0].any()


def test_anti_windup_freezes_adaptation_while_clipped():
    g = shipped()
    tr = simulate('backstepping_dt', g, PlantParams(), 'step:0.3', duration=1.0, current_limit=0.004)
    names = list(tr.estimate_names)
    th = tr.estimates[0][:, [names.index(n) for n in names if n.startswith('theta')]]
    clipped = np.abs(tr.u[0, :-1]) >= 0.004 * (1 - 1e-12)
    assert clipped.sum() > 20
    changed = np.any(th[1:] != th[:-1], axis=1)
    assert not np.any(changed & clipped)             # estimates frozen on the tick after a clipped command
    assert np.any(changed & ~clipped)
    tr2 = simulate('backstepping_dt', dict(g, anti_windup=0), PlantParams(), 'step:0.3', duration=1.0,
                   current_limit=0.004)
    th2 = tr2.estimates[0][:, [names.index(n) for n in names if n.startswith('theta')]]
    assert np.any(np.any(th2[1:] != th2[:-1], axis=1) & clipped)


def test_projection_bounds_hold():
    tr = simulate('backstepping_dt', dict(shipped(), theta_max=0.2, d_max=0.05), plant_for('step_0.2'),
                  'step:0.2', duration=5.0)
    names = list(tr.estimate_names)
    est = tr.estimates[0]
    assert np.max(np.abs(est[:, names.index('d_hat')])) <= 0.05 + 1e-15
    assert np.max(np.abs(est[:, [names.index(n) for n in names if n.startswith('theta')]])) <= 0.2 + 1e-15


def test_batch_equals_single_and_bumpless_entry():
    g = laws.gain_vector('backstepping_dt', shipped())
    G = np.stack([g, laws.gain_vector('backstepping_dt', dict(shipped(), c1=10.0))])
    trb = simulate_batch('backstepping_dt', G, paper_step_plant(), 'sine:0.05,1', duration=1.0)
    tr1 = simulate('backstepping_dt', G[1], paper_step_plant(), 'sine:0.05,1', duration=1.0)
    np.testing.assert_array_equal(trb.u[1], tr1.u[0])
    # switching into backstepping_dt: its first output equals the present output
    meas = np.array([0.15, 0.3, 3e6])
    ref = np.array([0.2, 0.0, 0.0, 0.0])
    nom = laws.nominal_vector()
    cs = laws.init_cstate()
    laws.bumpless_init(laws.BACKSTEPPING_DT, meas, ref, g, cs, nom, 0.0042, 0.05)
    u, _ = laws.control_step(laws.BACKSTEPPING_DT, meas, ref, g, cs, nom, 1e-3)
    assert u == pytest.approx(0.0042, abs=1e-12)


@pytest.mark.ros
def test_node_runs_backstepping_dt_from_its_yaml(ros_context):
    """The controller node with config/backstepping_dt.yaml runs the same kernel as the simulator; a swap
    to SMC and back into backstepping_dt stays bumpless and on target."""
    import rclpy
    from rcl_interfaces.msg import Parameter as ParamMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from ehss_msgs.msg import ControllerState, PlantState, ValveCommand
    from ehss_plant.model import measure, plant_tick_carry
    from rosutil import call_service, spin_until, start_executable, wait_for_match

    context, executor = ros_context
    proc = start_executable('ehss_controller', 'controller',
                            ['--ros-args', '--params-file', str(CONFIG), '-p', 'use_sim_time:=true',
                             '-p', 'publish_divider:=1'],   # controller_state of every step
                            lifetime=120.0)
    try:
        node = rclpy.create_node('test_bsdt_plant', namespace='/ehss', context=context)
        executor.add_node(node)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
        pub = node.create_publisher(PlantState, 'plant_state', qos)
        cmds: dict[int, float] = {}
        names: dict[int, str] = {}
        sub = node.create_subscription(ValveCommand, 'valve_command',
                                       lambda m: cmds.__setitem__(int(m.step), float(m.current)), qos)
        csub = node.create_subscription(ControllerState, 'controller_state',
                                        lambda m: names.__setitem__(int(m.step), m.controller), 100)
        set_cli = node.create_client(SetParameters, 'ehss_controller/set_parameters')
        for ep in (pub, sub, csub):
            assert wait_for_match(executor, ep, 30.0), proc.output()
        plant = paper_step_plant()
        p = plant.pack()
        x = plant.initial_state()
        h = 0.0   # the integrator step carried from tick to tick (as in the plant node)
        xs, us = [], []

        def lockstep(k: int) -> None:
            nonlocal x, h
            pos, vel, prs = measure(x, np.zeros(3), p)
            msg = PlantState()
            msg.step, msg.time = k, k * plant.dt
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
            msg.position, msg.velocity, msg.load_pressure = pos, vel, prs
            # the controller's readers are best effort (issue 25): a state sent before its subscription is
            # fully matched can be lost, so it is sent again until answered (the controller answers a
            # step once; a repeat is not a new step), as the plant node's lockstep republish does
            for _ in range(20):
                pub.publish(msg)
                if spin_until(executor, lambda: k in cmds, 0.5):
                    break
            assert k in cmds, f'no command for step {k}\n{proc.output()}'
            xs.append(x.copy())
            us.append(cmds[k])
            x, h = plant_tick_carry(x, cmds[k], k * plant.dt, p, 0.0, h)

        def set_controller(name: str) -> bool:
            pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=name)
            req = SetParameters.Request(parameters=[ParamMsg(name='controller', value=pv)])
            return call_service(executor, set_cli, req).results[0].successful

        n1 = 600
        for k in range(n1):
            lockstep(k)
        sim = simulate('backstepping_dt', shipped(), plant, 'step:0.2', duration=(n1 - 1) * plant.dt)
        pos = np.array([s[2] for s in xs])
        assert np.max(np.abs(pos - sim.position[0])) < 1e-6
        assert spin_until(executor, lambda: n1 - 1 in names, 5.0)
        assert names[n1 - 1] == 'backstepping_dt'
        assert set_controller('smc')
        for k in range(n1, n1 + 200):
            lockstep(k)
        assert set_controller('backstepping_dt')
        k_sw = n1 + 200
        for k in range(k_sw, k_sw + 400):
            lockstep(k)
        assert spin_until(executor, lambda: k_sw in names, 5.0) and names[k_sw] == 'backstepping_dt'
        typical = np.median(np.abs(np.diff(us[k_sw - 100:k_sw]))) + 1e-6
        assert abs(us[k_sw] - us[k_sw - 1]) < 10 * typical
        assert abs(xs[-1][2] - 0.2) < 5e-3
        assert max(abs(u) for u in us) <= LIMIT + 1e-15
    finally:
        rc = proc.stop()
    assert rc in (0, -2, 130), proc.output()


def test_model_evaluator_tunes_at_a_command_delay():
    """EpisodeSpec.command_delay_ticks reaches the kernel: the tuner's model evaluator scores an episode with
    the delay exactly as the closed-loop simulator does, and differently from no delay (ABC tunes for it)."""
    from ehss_controller import experiments
    from ehss_controller.objective import score_traces as score
    from ehss_tuner.episodes import EpisodeSpec
    from ehss_tuner.evaluators import ModelEvaluator

    def spec(delay: int) -> EpisodeSpec:
        return EpisodeSpec(law='backstepping_dt', plant=experiments.plant('step_0.2'),
                           reference=experiments.EXPERIMENTS['step_0.2'].reference_text, duration=2.0,
                           command_delay_ticks=delay)
    X = np.array([[200.0], [300.0]])                       # two candidate c3 values, one batch
    j2 = ModelEvaluator(['c3'], spec(2))(X)
    j0 = ModelEvaluator(['c3'], spec(0))(X)
    for i, c3 in enumerate(X[:, 0]):
        tr = simulate('backstepping_dt', {'c3': c3}, experiments.plant('step_0.2'), 'step:0.2', duration=2.0,
                      command_delay_ticks=2)
        assert j2[i] == score(tr)['objective'][0]
    assert np.all(j2 != j0)
