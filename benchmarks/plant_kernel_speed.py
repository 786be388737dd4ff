"""Plant model kernel speed (part of ``bench plant``): 20 s PID and backstepping episodes, bang-bang and
a tick that spends its whole step budget, next to the previous 3-sub-step RK4 scheme on the same model
(``ehss_lab.plant_rk4``), solve_ivp DOP853 and the node path (``bench_kernel``, ``kernel_figures``).
"""

from __future__ import annotations

import time

import numpy as np
from plant_kernel_accuracy import _relief_share, step_profile

from ehss_lab.bench import figure, paper_optimum


def _rk4_kernels():
    """The previous scheme's kernels (``ehss_lab.plant_rk4``; no longer in the product path)."""
    from ehss_lab import plant_rk4
    return plant_rk4.rk4_run, plant_rk4.pid_episode, plant_rk4.pid_batch


def _ivp_pid_episode(p, n, kp, ki, kd, r):
    from scipy.integrate import solve_ivp

    from ehss_plant import model as m
    x = np.zeros(4)
    integ = 0.0
    dt = p[m.P_DT]
    J = 0.0
    for k in range(n):
        e = r - x[2]
        integ += e * dt
        u = kp * e + ki * integ - kd * x[1]
        x[3] = m.limit_current(u, p)
        sol = solve_ivp(lambda t, y, u=u: m.derivative(t, y, u, p, 0.0), (k * dt, (k + 1) * dt), x,
                        method='DOP853', rtol=1e-10, atol=1e-13)
        x = sol.y[:, -1].copy()
        if (k + 1) % 10 == 0:
            J += (x[2] - r) ** 2 + u * u
    return x[2], J


def _python_loop_jitted_tick(p, n, kp, ki, kd, r):
    from ehss_plant import model as m
    x = np.zeros(4)
    integ = 0.0
    dt = p[m.P_DT]
    J = 0.0
    for k in range(n):
        e = r - x[2]
        integ += e * dt
        u = kp * e + ki * integ - kd * x[1]
        x = m.plant_tick(x, u, k * dt, p, 0.0)
        if (k + 1) % 10 == 0:
            J += (x[2] - r) ** 2 + u * u
    return x[2], J


def _timed(fn, reps: int, cpu: bool = True):
    """Median time over reps and the last result: process CPU time (survives load on a shared VM; single
    thread) or, cpu=False, wall time (parallel kernels, whose CPU time sums the threads)."""
    clock = time.process_time if cpu else time.perf_counter
    ts, out = [], None
    for _ in range(reps):
        t = clock()
        out = fn()
        ts.append(clock() - t)
    return float(np.median(ts)), out


def _bsc_commands(duration: float):
    """The paper's backstepping at Table 2's optimum (``paper_optimum``) on the paper's first experiment
    (0.2 m step, d = 0.1 m/s: the episode of the Table 2 ABC run): closed-loop episode and its commands."""
    from ehss_controller import laws
    from ehss_controller.closed_loop import simulate
    from ehss_controller.experiments import EXPERIMENTS, TABLE2
    from ehss_controller.experiments import plant as experiment_plant
    law, gains = paper_optimum()
    plant = experiment_plant(TABLE2.experiment)
    ref = EXPERIMENTS[TABLE2.experiment].reference_text
    g = laws.gain_vector(law, gains)
    simulate(law, g, plant, ref, duration=0.01)  # compile

    def episode():
        return simulate(law, g, plant, ref, duration=duration)
    return plant, episode


def bench_kernel(repeats: int, quick: bool) -> dict:
    """Kernel cost and accuracy next to the 3-sub-step RK4 baseline (same model): PID and backstepping
    episodes, the envelope's hardest ticks and a tick that spends its whole step budget."""
    from ehss_plant import model as m
    from ehss_plant.model import PlantParams
    rk4, pid_episode, pid_batch = _rk4_kernels()
    pp = PlantParams()
    p = pp.pack()
    n = 20_000
    g = (0.02, 0.01, 2e-4, 0.2)
    pid_episode(p, 10, *g, 0)
    pid_episode(p, 10, *g, 3)
    pid_batch(4, p, 10, *g)
    reps = max(5, repeats * 3)
    t_pid, (x_pid, J_pid) = _timed(lambda: pid_episode(p, n, *g, 0), reps)
    t_rk4, (x_rk4, J_rk4) = _timed(lambda: pid_episode(p, n, *g, 3), reps)
    N = 64
    t_pbatch, xb = _timed(lambda: pid_batch(N, p, n, *g), repeats, cpu=False)
    t_pid_wall, _ = _timed(lambda: pid_episode(p, n, *g, 0), reps, cpu=False)
    _, att_pid, _, _ = m.run_ticks_stats(np.zeros(4), np.zeros(1), 0.0, p, np.zeros(1))
    t_node, (x_node, _) = _timed(lambda: _python_loop_jitted_tick(p, n, *g), repeats)
    n_ivp = 5000 if quick else n
    t_ivp, (x_ivp, J_ivp) = _timed(lambda: _ivp_pid_episode(p, n_ivp, *g), 1)
    t_ivp *= n / n_ivp
    # backstepping optimum: closed loop (law + plant) and its commands replayed open loop (plant only)
    plant, episode = _bsc_commands(20.0)
    t_bsc, tr = _timed(episode, repeats, cpu=False)  # prange kernel (N = 1): wall time
    U = tr.u[0, :-1].copy()
    pb = plant.pack()
    x0 = plant.initial_state()
    m.run_ticks(x0, U[:10], 0.0, pb, np.zeros(10))
    t_bplant, (Xb, att_b, rej_b, frc_b) = _timed(lambda: m.run_ticks_stats(x0, U, 0.0, pb, np.zeros(U.size)),
                                                 repeats)
    rk4(x0, U[:10], pb, 3)
    t_brk4, Xo = _timed(lambda: rk4(x0, U, pb, 3), repeats)
    # the hardest envelope input (bang-bang at the rated current every tick) and a tick that spends the
    # whole budget (tolerance 1e-14: every tick runs max_substeps attempts)
    nb = 2000
    Ubang = pp.rated_current * (-1.0) ** np.arange(nb)
    t_bang, (_, att_bang, _, _) = _timed(lambda: m.run_ticks_stats(np.zeros(4), Ubang, 0.0, p, np.zeros(nb)),
                                         repeats)
    t_bang_rk4, _ = _timed(lambda: rk4(np.zeros(4), Ubang, p, 3), repeats)
    p_cap = pp.replace(tolerance=1e-14).pack()
    m.run_ticks(np.zeros(4), Ubang[:2], 0.0, p_cap, np.zeros(2))
    t_cap, (_, att_cap, _, _) = _timed(
        lambda: m.run_ticks_stats(np.zeros(4), Ubang, 0.0, p_cap, np.zeros(nb)), repeats)
    x_cap = np.array([0.5 * pp.Pd, 1.0, 0.1, 0.0])
    m.plant_tick(x_cap, pp.rated_current, 0.0, p_cap, 0.0)

    def node_worst():
        ts = np.empty(200)
        c = time.process_time()
        for k in range(200):
            t = time.perf_counter()
            m.plant_tick(x_cap, pp.rated_current, 0.0, p_cap, 0.0)
            ts[k] = time.perf_counter() - t
        return ts, (time.process_time() - c) / 200
    worst = [node_worst() for _ in range(repeats)]
    node_ts = np.concatenate([w[0] for w in worst])
    node_cpu = float(np.median([w[1] for w in worst]))
    return {
        'pid_episode_s': t_pid, 'pid_episode_rk4x3_s': t_rk4, 'pid_objective': J_pid,
        'pid_objective_rk4x3': J_rk4, 'pid_objective_solve_ivp': J_ivp if not quick else None,
        'pid_objective_rel_error': abs(J_pid / J_ivp - 1) if not quick else None,
        'pid_objective_rel_error_rk4x3': abs(J_rk4 / J_ivp - 1) if not quick else None,
        'pid_episode_solve_ivp_s': t_ivp, 'pid_batch64_per_episode_s': t_pbatch / N,
        'pid_episode_wall_s': t_pid_wall,
        'pid_batch_equals_single': bool(float(xb[0]) == x_pid), 'pid_node_path_s': t_node,
        'node_path_equals_kernel': bool(x_node == x_pid),
        'bsc_closed_loop_episode_s': t_bsc, 'bsc_plant_only_s': t_bplant, 'bsc_plant_only_rk4x3_s': t_brk4,
        'bsc_attempts_per_tick_mean': float(att_b.mean()), 'bsc_attempts_per_tick_max': int(att_b.max()),
        'bsc_forced_total': int(frc_b.sum()),
        'bsc_rejected_per_tick_mean': float(rej_b.mean()),
        **_relief_share(Xb, att_b, plant),
        'bsc_step_profile_first_1s': step_profile(plant, U[:1000]),
        'bsc_replay_equals_closed_loop': bool(np.array_equal(Xb[:, 2], tr.position[0])),
        'bsc_rk4x3_vs_kernel_max_dx3_m': float(np.nanmax(np.abs(Xo[:, 2] - Xb[:, 2]))),
        'bang_tick_s': t_bang / nb, 'bang_tick_rk4x3_s': t_bang_rk4 / nb,
        'bang_attempts_per_tick_mean': float(att_bang.mean()),
        'bang_attempts_per_tick_max': int(att_bang.max()),
        'budget_tick_s': t_cap / nb, 'budget_attempts': int(att_cap.max()),
        'node_worst_tick_p50_s': float(np.percentile(node_ts, 50)),
        'node_worst_tick_p99_s': float(np.percentile(node_ts, 99)),
        'node_worst_tick_max_s': float(node_ts.max()), 'node_worst_tick_cpu_s': node_cpu,
        'attempts_at_rest': int(att_pid[0]),
    }


def kernel_figures(kn: dict, reps: int) -> list[dict]:
    """Figure rows of ``bench_kernel``."""
    fig = []

    def add(name, value, unit, baseline_name, baseline, target=None, better='lower'):
        fig.append(figure(name, value, unit, baseline_name, baseline, repeats=reps, target=target,
                          better=better))
    add('20 s PID episode, jitted kernel (Dormand-Prince, error control)', kn['pid_episode_s'], 's',
        'same episode, 3 RK4 sub-steps per tick (the previous scheme)', kn['pid_episode_rk4x3_s'])
    add('20 s PID episode, jitted kernel vs solve_ivp DOP853 rtol 1e-10', kn['pid_episode_s'], 's',
        'solve_ivp DOP853 rtol 1e-10 (the accuracy reference)', kn['pid_episode_solve_ivp_s'])
    add('20 s PID episode, batch of 64 (per episode, prange over episodes; wall)',
        kn['pid_batch64_per_episode_s'], 's', 'single jitted episode, wall', kn['pid_episode_wall_s'])
    add('20 s PID episode, Python loop calling jitted plant_tick (node path)', kn['pid_node_path_s'], 's',
        'single jitted episode', kn['pid_episode_s'])
    add('20 s paper backstepping at Table 2 optimum, 0.2 m step (bang-bang 10 mA), closed loop (wall)',
        kn['bsc_closed_loop_episode_s'], 's', 'target', 0.02, 'value <= 0.02')
    add('20 s paper backstepping-optimum commands, plant only, jitted kernel', kn['bsc_plant_only_s'], 's',
        'same commands, 3 RK4 sub-steps per tick', kn['bsc_plant_only_rk4x3_s'])
    add('bang-bang at the rated current every tick, kernel per tick', kn['bang_tick_s'] * 1e6, 'us',
        '3 RK4 sub-steps per tick', kn['bang_tick_rk4x3_s'] * 1e6)
    add(f'tick spending its whole budget ({kn["budget_attempts"]} attempts), kernel',
        kn['budget_tick_s'] * 1e6, 'us', 'target', 50.0, 'value <= 50')
    add('tick spending its whole budget, node path (Python call of plant_tick), CPU time',
        kn['node_worst_tick_cpu_s'] * 1e6, 'us', 'target', 50.0, 'value <= 50')
    add('tick spending its whole budget, node path, wall p99 (includes preemption)',
        kn['node_worst_tick_p99_s'] * 1e6, 'us', 'node path CPU time', kn['node_worst_tick_cpu_s'] * 1e6)
    add('tick spending its whole budget, node path, max', kn['node_worst_tick_max_s'] * 1e6, 'us',
        'node path p50', kn['node_worst_tick_p50_s'] * 1e6)
    return fig
