"""Benchmark the step-QP solvers (proxsuite, lvi, rnn) on the ball-catch run's step problems.

The problems are those of ``tests/test_solvers.py::_ball_catch_problems``: ``--n`` of them
sampled evenly from the planner's ball-catch run (or, without a planner, random humanoid
postures). With ``--consecutive`` they are ``--n`` consecutive steps from the middle of the run
instead, which is how the planner warm-starts a solver. Each solver is one instance,
warm-started along the sequence; accuracy is against a cold ProxSuite solve of each problem.

    python scripts/bench_solvers.py                  # 500 problems, all three solvers
    python scripts/bench_solvers.py --n 100 --solvers lvi rnn
    python scripts/bench_solvers.py --consecutive --n 1000

Prints, per solver: median and 90th-percentile time per step [us], median and max
iterations, converged count, and the largest ``||x - x_ref|| / max(1, ||x_ref||)``.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if importlib.util.find_spec("mgddf_pin") is None:  # not installed: this checkout's
    sys.path.insert(0, str(ROOT))  # (else the installed one, with its compiled kernels)

from mgddf_pin.step.solvers import StepProblem, make_solver
from mgddf_pin.step.solvers.proxsuite_ import ProxSuiteSolver

SOLVERS = ("proxsuite", "lvi", "rnn")


def _test_module() -> ModuleType:
    """``tests/test_solvers.py`` loaded as a module (the one source of the problems)."""
    spec = importlib.util.spec_from_file_location("_test_solvers", ROOT / "tests" /
                                                  "test_solvers.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load_problems(n: int, consecutive: bool = False) -> list[StepProblem]:
    """``n`` ball-catch step problems (evenly sampled, or consecutive from mid-run)."""
    tests = _test_module()
    if consecutive:
        log = tests._planner_problems()
        if log is None:
            raise SystemExit("--consecutive needs the planner's problem log "
                             "(mgddf_pin.loops.planner)")
        start = max(0, (len(log) - n) // 2)
        return list(log[start:start + n])
    return tests._ball_catch_problems(n)


def bench(name: str, problems: Sequence[StepProblem], x_ref: Sequence[np.ndarray | None],
          **options: object) -> dict[str, float]:
    """Solve ``problems`` in order with one ``name`` solver; per-step statistics.

    ``x_ref[i]`` is the reference solution of problem i, None where it has none (an
    infeasible step): those count in time and iterations but not in the error.
    """
    solver = make_solver(name, **options)
    times, iters, conv, errs = [], [], 0, []
    clock = time.perf_counter_ns
    for p, xr in zip(problems, x_ref, strict=True):
        t0 = clock()
        res = solver.solve(p)
        times.append((clock() - t0) / 1e3)
        iters.append(res.iterations)
        conv += bool(res.converged)
        if res.converged and xr is not None:
            errs.append(np.linalg.norm(res.x - xr) / max(1.0, np.linalg.norm(xr)))
    return {
        "median_us": float(np.median(times)), "p90_us": float(np.percentile(times, 90)),
        "median_iter": float(np.median(iters)), "max_iter": float(np.max(iters)),
        "converged": conv, "max_rel_err": float(max(errs)) if errs else float("nan"),
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=500, help="number of step problems (500)")
    ap.add_argument("--solvers", nargs="+", default=list(SOLVERS), choices=SOLVERS)
    ap.add_argument("--consecutive", action="store_true",
                    help="n consecutive steps from mid-run instead of n evenly sampled ones")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error("--n must be >= 1")
    problems = load_problems(args.n, args.consecutive)
    x_ref = []
    for p in problems:
        ref = ProxSuiteSolver().solve(p)  # cold reference
        x_ref.append(ref.x if ref.converged else None)
    source = "consecutive" if args.consecutive else "evenly sampled"
    print(f"{len(problems)} ball-catch step problems ({source}), n={problems[0].n}, "
          f"m={problems[0].m}; {sum(x is None for x in x_ref)} without a reference solution")
    head = (f"{'solver':<10} {'median us':>10} {'p90 us':>10} {'median it':>10} "
            f"{'max it':>8} {'converged':>10} {'max rel err':>12}")
    print(head)
    print("-" * len(head))
    for name in args.solvers:
        s = bench(name, problems, x_ref)
        print(f"{name:<10} {s['median_us']:>10.1f} {s['p90_us']:>10.1f} "
              f"{s['median_iter']:>10.0f} {s['max_iter']:>8.0f} "
              f"{s['converged']:>5}/{len(problems):<4} {s['max_rel_err']:>12.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
