#!/usr/bin/env python3
"""The machine's floating-point peak for numba code: fused multiply-add micro-kernels, scalar and SIMD.

- scalar: 10 independent chains ``x = x * b + a`` (enough to cover the FMA latency on two FMA ports),
  compiled to ``vfmadd..sd``;
- SIMD: 64 doubles, 8 FMAs on each per load/store (register-bound, not store-bound), compiled to packed
  ``vfmadd..pd`` of the width numba picks (256-bit ymm by default on this CPU; run with
  ``--wide`` to let LLVM use 512-bit zmm: ``NUMBA_CPU_FEATURES`` without ``prefer-256-bit``);
- each on 1 core and on every core (``prange``, one kernel per core).

Two flops per FMA. Prints one JSON object: GFLOP/s (wall and per CPU-second), the FMA instructions found
in the compiled code, the CPU name. Used by ``benchmarks/bench_tuner.py``.

    benchmarks/flops_peak.py [--wide] [--seconds 0.5]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time

import numba
import numpy as np

A, B = 1e-7, 0.999999
WIDTH = 64      # doubles per SIMD block
DEPTH = 8       # FMAs per element per load/store


@numba.njit(fastmath={'contract'})
def fma_scalar(n: int, a: float, b: float) -> float:
    x0, x1, x2, x3, x4 = a, a + 1.0, a + 2.0, a + 3.0, a + 4.0
    x5, x6, x7, x8, x9 = a + 5.0, a + 6.0, a + 7.0, a + 8.0, a + 9.0
    for _ in range(n):
        x0 = x0 * b + a
        x1 = x1 * b + a
        x2 = x2 * b + a
        x3 = x3 * b + a
        x4 = x4 * b + a
        x5 = x5 * b + a
        x6 = x6 * b + a
        x7 = x7 * b + a
        x8 = x8 * b + a
        x9 = x9 * b + a
    return x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7 + x8 + x9


@numba.njit(fastmath={'contract'})
def fma_simd(n: int, acc: np.ndarray, a: float, b: float) -> float:
    for _ in range(n):
        for j in range(acc.shape[0]):
            x = acc[j]
            x = x * b + a
            x = x * b + a
            x = x * b + a
            x = x * b + a
            x = x * b + a
            x = x * b + a
            x = x * b + a
            x = x * b + a
            acc[j] = x
    return acc.sum()


@numba.njit(fastmath={'contract'}, parallel=True)
def fma_scalar_cores(n: int, a: float, b: float, cores: int) -> float:
    s = np.zeros(cores)
    for c in numba.prange(cores):
        s[c] = fma_scalar(n, a + c, b)
    return s.sum()


@numba.njit(fastmath={'contract'}, parallel=True)
def fma_simd_cores(n: int, accs: np.ndarray, a: float, b: float) -> float:
    s = np.zeros(accs.shape[0])
    for c in numba.prange(accs.shape[0]):
        s[c] = fma_simd(n, accs[c], a, b)
    return s.sum()


def _fma_kinds(kernel) -> dict:
    asm = '\n'.join(kernel.inspect_asm().values())
    return {k: len(re.findall(p, asm)) for k, p in (('sd', r'vfmadd\d+sd'), ('xmm', r'vfmadd\d+pd\s+%?xmm'),
                                                      ('ymm', r'vfmadd\d+pd\s+%?ymm'),
                                                      ('zmm', r'vfmadd\d+pd\s+%?zmm'))}


def _timed(fn, flop: float, repeats: int = 3) -> dict:
    walls, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    w, c = min(walls), min(cpus)   # best of: the machine's capability, not the neighbours' share
    return {'gflops_wall': flop / w / 1e9, 'gflops_per_cpu_s': flop / c / 1e9, 'wall_s': w, 'cpu_s': c}


def measure(seconds: float = 0.5) -> dict:
    """GFLOP/s of the four kernels (each sized to about ``seconds`` at peak)."""
    cores = os.cpu_count() or 1
    numba.set_num_threads(cores)
    fma_scalar(10, A, B)
    acc = np.ones(WIDTH)
    fma_simd(10, acc, A, B)
    accs = np.ones((cores, WIDTH))
    fma_scalar_cores(10, A, B, cores)
    fma_simd_cores(10, accs, A, B)
    ns = int(seconds * 12e9 / 20)               # scalar: ~12 GFLOP/s a core, 20 flops an iteration
    nv = int(seconds * 50e9 / (2 * DEPTH * WIDTH))
    out = {
        'scalar_1_core': _timed(lambda: fma_scalar(ns, A, B), 20.0 * ns),
        'scalar_all_cores': _timed(lambda: fma_scalar_cores(ns, A, B, cores), 20.0 * ns * cores),
        'simd_1_core': _timed(lambda: fma_simd(nv, acc, A, B), 2.0 * DEPTH * WIDTH * nv),
        'simd_all_cores': _timed(lambda: fma_simd_cores(nv, accs, A, B), 2.0 * DEPTH * WIDTH * nv * cores),
    }
    import llvmlite.binding as ll
    out['fma_instructions'] = {'scalar': _fma_kinds(fma_scalar), 'simd': _fma_kinds(fma_simd)}
    out['cores'] = cores
    out['cpu_name'] = ll.get_host_cpu_name()
    out['numba_cpu_features'] = os.environ.get('NUMBA_CPU_FEATURES', '')
    return out


def wide_env() -> dict:
    """Environment that lets numba/LLVM emit 512-bit vectors (host features without prefer-256-bit)."""
    import llvmlite.binding as ll
    return {**os.environ, 'NUMBA_CPU_NAME': ll.get_host_cpu_name(),
            'NUMBA_CPU_FEATURES': ll.get_host_cpu_features().flatten() + ',-prefer-256-bit'}


def measure_in_subprocess(wide: bool, seconds: float = 0.5) -> dict:
    """:func:`measure` in a fresh interpreter (``wide``: with :func:`wide_env`)."""
    env = wide_env() if wide else dict(os.environ)
    r = subprocess.run([sys.executable, __file__, '--seconds', str(seconds)], env=env, capture_output=True,
                       text=True, timeout=300, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--wide', action='store_true', help='allow 512-bit vectors (re-runs itself)')
    ap.add_argument('--seconds', type=float, default=0.5, help='size of each kernel run [s at peak]')
    args = ap.parse_args(argv)
    if args.wide:
        print(json.dumps(measure_in_subprocess(True, args.seconds)))
    else:
        print(json.dumps(measure(args.seconds)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
