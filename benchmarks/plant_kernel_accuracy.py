"""Plant model kernel accuracy and where its steps go (part of ``bench plant``): the step-size profile of
an open-loop run, the relief valves' share of the step attempts, and the cost candidates (relief sizings,
kernel tolerances) against the kernel at tolerance 1e-13 (docs/plant.md).
"""

from __future__ import annotations

import numpy as np

from ehss_lab.bench import paper_optimum


def _relief_share(X: np.ndarray, att: np.ndarray, plant) -> dict:
    """Where the step attempts go: ticks that start or end with the relief valves open (|x1| > Pc)."""
    pc = plant.relief_crack * plant.Pd
    inside = np.maximum(np.abs(X[:-1, 0]), np.abs(X[1:, 0])) > pc
    return {'bsc_relief_tick_share': float(inside.mean()),
            'bsc_relief_attempt_share': float(att[inside].sum() / att.sum()),
            'bsc_attempts_in_relief_ticks': float(att[inside].mean()) if inside.any() else 0.0,
            'bsc_attempts_in_other_ticks': float(att[~inside].mean()) if (~inside).any() else 0.0}


def _error_components(m, t, tr, h, y, k1, i0, ul, c, p) -> np.ndarray:
    """|local error| of one Dormand-Prince step per state (x1, x2, x3), each over its own tolerance."""
    a = ((m._A21,), (m._A31, m._A32), (m._A41, m._A42, m._A43), (m._A51, m._A52, m._A53, m._A54),
         (m._A61, m._A62, m._A63, m._A64, m._A65), (m._B1, 0.0, m._B3, m._B4, m._B5, m._B6))
    cs = (m._C2, m._C3, m._C4, m._C5, 1.0, 1.0)
    ks = [np.asarray(k1)]
    for row, ci in zip(a, cs, strict=True):
        yi = y + h * sum(aij * kj for aij, kj in zip(row, ks, strict=True))
        ks.append(np.asarray(m._f(t, tr + ci * h, yi[0], yi[1], yi[2], i0, ul, c, 0.0)))
    e = (m._E1, 0.0, m._E3, m._E4, m._E5, m._E6, m._E7)
    err = np.abs(h * sum(ei * ki for ei, ki in zip(e, ks, strict=True)))
    tol = p[m.P_TOL]
    return err / np.array([tol * m.TOL_PRESSURE_PER_VELOCITY, tol, tol * m.TOL_POSITION_PER_VELOCITY])


def step_profile(plant, U: np.ndarray) -> dict:
    """Where the step attempts of an open-loop run go: the kernel's step-size control replayed attempt by
    attempt (the jitted ``_dp5_step``; error control as in ``_advance``, no forced steps), recording h, the
    pressure equation's local eigenvalue lambda = d(dx1/dt)/dx1 (central difference), the error component
    that decides, and whether the step crosses the relief valves' cracking pressure."""
    from ehss_plant import model as m
    p = plant.pack()
    c = m._rhs_consts(p)
    dt, pc = p[m.P_DT], p[m.P_RELIEF_PC]
    rows = []
    y = plant.initial_state()[:3].astype(float)
    h_carry = 0.0
    for k, u in enumerate(U):
        ul = m.limit_current(float(u), p)
        t, tr, first = k * dt, 0.0, True
        h = m._first_step(h_carry, dt)   # the step-size carry-over, as in the kernel
        k1 = m._f(t, 0.0, y[0], y[1], y[2], ul, ul, c, 0.0)
        while tr < dt:
            last = h >= (dt - tr) * (1.0 - 1e-12)
            wanted = h
            h = dt - tr if last else h
            z1, z2, z3, q1, q2, q3, err = m._dp5_step(t, tr, h, y[0], y[1], y[2], *k1, ul, ul, c, 0.0)
            e = 1.0
            lam = (m._rhs_c(t + tr, y[0] + e, y[1], y[2], ul, c, 0.0)[0]
                   - m._rhs_c(t + tr, y[0] - e, y[1], y[2], ul, c, 0.0)[0]) / (2 * e)
            dom = int(np.argmax(_error_components(m, t, tr, h, y, k1, ul, ul, c, p)))
            crack = (abs(y[0]) - pc) * (abs(z1) - pc) < 0.0
            rows.append((h, abs(lam) * h, dom, err <= 1.0, crack, first))
            first = False
            if err <= 1.0:
                tr = dt if last else tr + h
                y, k1 = np.array([z1, z2, z3]), (q1, q2, q3)
                h *= m._step_factor(err)
                h_carry = max(h, wanted)
            else:
                h *= min(m._step_factor(err), 0.9)
    r = np.array(rows, dtype=float)
    acc, rej = r[:, 3] > 0, r[:, 3] == 0
    dom = r[:, 2].astype(int)
    crossing = r[:, 4] > 0
    return {'ticks': int(len(U)), 'attempts_per_tick': len(r) / len(U),
            'rejected_per_tick': float(rej.sum() / len(U)),
            'accepted_h_us_p10_p50_p90': [float(v) for v in np.percentile(r[acc, 0] * 1e6, [10, 50, 90])],
            'accepted_h_lambda_p10_p50_p90_p99':
                [float(v) for v in np.percentile(r[acc, 1], [10, 50, 90, 99])],
            'dp5_stability_limit_h_lambda': 3.3,
            'deciding_component_share_x1_x2_x3': [float(v) for v in np.bincount(dom, minlength=3) / len(r)],
            'rejections_deciding_component_share_x1_x2_x3':
                [float(v) for v in np.bincount(dom[rej], minlength=3) / max(1, rej.sum())],
            'attempts_crossing_crack_share': float(crossing.mean()),
            'crack_crossing_rejected_share': float(rej[crossing].mean()) if crossing.any() else 0.0,
            'rejections_that_are_the_whole_tick_first_attempt':
                float((rej & (r[:, 5] > 0)).sum() / max(1, rej.sum()))}


#: candidate changes against the bang-bang cost (docs/plant.md, "Where the bang-bang cost goes")
RELIEF_CANDIDATES = ({}, {'relief_flow': 0.0175}, {'relief_crack': 0.8},
                     {'relief_crack': 0.8, 'relief_flow': 0.0175}, {'relief_crack': 0.9},
                     {'relief_flow': 0.0})
TOLERANCE_CANDIDATES = (1e-8, 2e-8, 3e-8, 5e-8, 1e-7)


def _adversarial_commands(rated: float, n: int = 3000) -> list[np.ndarray]:
    """Bang-bang, hold-then-close/reverse, a 2.33 Hz square wave and 20 random telegraphs at the rating."""
    rng = np.random.default_rng(1)
    out = [rated * (-1.0) ** np.arange(n), np.r_[np.full(100, rated), np.zeros(n - 100)],
           np.r_[np.full(100, rated), np.full(n - 100, -rated)],
           rated * np.sign(np.sin(2 * np.pi * 2.33 * np.arange(n) * 1e-3) + 1e-9)]
    for _ in range(20):
        hold = int(rng.integers(1, 300))
        out.append(rated * np.repeat(rng.choice([-1.0, 0.0, 1.0], n // hold + 1), hold)[:n])
    return out


def _paper_episode(changes: dict, key: str) -> dict:
    """The paper's law at Table 2's optimum, 20 s on experiment ``key`` with plant ``changes``: objective,
    step attempts, peak |x1|, and the error of the first 2 s against the kernel at tolerance 1e-13."""
    from ehss_controller import laws
    from ehss_controller.closed_loop import simulate
    from ehss_controller.experiments import EXPERIMENTS
    from ehss_controller.experiments import plant as experiment_plant
    from ehss_controller.objective import objective
    from ehss_plant import model as m
    law, gains = paper_optimum()
    plant = experiment_plant(key, **changes)
    tr = simulate(law, laws.gain_vector(law, gains), plant, EXPERIMENTS[key].reference_text, duration=20.0)
    U, x0 = tr.u[0, :-1].copy(), plant.initial_state()
    X, att, _, _ = m.run_ticks_stats(x0, U, 0.0, plant.pack(), np.zeros(U.size))
    tight = plant.replace(tolerance=1e-13, max_substeps=100_000).pack()
    Xr = m.run_ticks(x0, U[:2000], 0.0, tight, np.zeros(2000))
    return {'objective': float(np.asarray(objective(tr.t, tr.e1, tr.u)).ravel()[0]),
            'attempts_per_tick': float(att.mean()),
            'max_abs_x1_over_Pd': float(np.abs(X[:, 0]).max() / plant.Pd),
            'dx1_over_Pd_2s': float(np.abs(X[:2001, 0] - Xr[:, 0]).max() / plant.Pd),
            'dx3_m_2s': float(np.abs(X[:2001, 2] - Xr[:, 2]).max())}


def relief_candidates() -> list[dict]:
    """Relief-valve sizings: the paper's optimum on the 0.2 m step and the sine, and the largest |x1| and step
    count over the adversarial command set (each sizing changes the model: commands are re-simulated)."""
    from ehss_plant import model as m
    rows = []
    for changes in RELIEF_CANDIDATES:
        base = m.PlantParams(**changes)
        pk = base.pack()
        peak, att_max = 0.0, 0
        for U in _adversarial_commands(base.rated_current):
            X, att, _, _ = m.run_ticks_stats(np.zeros(4), U, 0.0, pk, np.zeros(U.size))
            peak, att_max = max(peak, float(np.abs(X[:, 0]).max() / base.Pd)), max(att_max, int(att.max()))
        rows.append({'plant': changes, 'step_0.2': _paper_episode(changes, 'step_0.2'),
                     'sine': _paper_episode(changes, 'sine'), 'adversarial_max_abs_x1_over_Pd': peak,
                     'adversarial_max_attempts': att_max})
    return rows


def tolerance_candidates(U_by_key: dict) -> list[dict]:
    """Kernel tolerances on the paper's optimum commands (2 s each, the four experiments) and bang-bang at the
    rating: attempts per tick and the worst error against the kernel at tolerance 1e-13 (same model)."""
    from ehss_controller.experiments import plant as experiment_plant
    from ehss_plant import model as m
    cases = {k: (experiment_plant(k), U[:2000]) for k, U in U_by_key.items()}
    base = m.PlantParams()
    cases['bang-bang at the rating'] = (base, base.rated_current * (-1.0) ** np.arange(2000))
    refs = {k: m.run_ticks(pl.initial_state(), U, 0.0,
                           pl.replace(tolerance=1e-13, max_substeps=100_000).pack(), np.zeros(U.size))
            for k, (pl, U) in cases.items()}
    rows = []
    for tol in TOLERANCE_CANDIDATES:
        row = {'tolerance': tol, 'worst_dx1_over_Pd': 0.0, 'worst_dx3_m': 0.0, 'attempts_per_tick': {}}
        for k, (pl, U) in cases.items():
            X, att, _, _ = m.run_ticks_stats(pl.initial_state(), U, 0.0, pl.replace(tolerance=tol).pack(),
                                             np.zeros(U.size))
            row['worst_dx1_over_Pd'] = max(row['worst_dx1_over_Pd'],
                                           float(np.abs(X[:, 0] - refs[k][:, 0]).max() / pl.Pd))
            row['worst_dx3_m'] = max(row['worst_dx3_m'], float(np.abs(X[:, 2] - refs[k][:, 2]).max()))
            row['attempts_per_tick'][k] = float(att.mean())
        rows.append(row)
    return rows


def _paper_commands(keys=('step_0.2', 'step_0.3', 'sine', 'multisine'), duration: float = 2.0) -> dict:
    from ehss_controller import laws
    from ehss_controller.closed_loop import simulate
    from ehss_controller.experiments import EXPERIMENTS
    from ehss_controller.experiments import plant as experiment_plant
    law, gains = paper_optimum()
    g = laws.gain_vector(law, gains)
    return {k: simulate(law, g, experiment_plant(k), EXPERIMENTS[k].reference_text,
                        duration=duration).u[0, :-1] for k in keys}
