#!/usr/bin/env python3
"""Reproduce section 6 of Mishra & Caro 2022: the vertical spiral, four solvers.

Paths: the paper's 50 poses, and the same spiral sampled at 1 kHz while the
platform moves at ``--speed`` (default 0.25 m/s). Protocols: ``gravity``
(w_e = weight, roll and pitch solved: physically consistent) and
``fixed_tension`` (the paper's: fixed t, w_e = W(s) t). Solvers, all
warm-started the paper's way (first pose and tensions given):

* ``ufknn``     - UFKNN, Gauss-Newton/LM in weight space (our default);
* ``ufknn_sgd`` - UFKNN with the paper's SGD and Table 1 settings;
* ``newton``    - damped Newton on the same model;
* ``scipy_lm``  - scipy.optimize.least_squares(method="lm"), analytic Jacobian,
  the paper's lsqnonlin settings (tol 1e-10, 2e5 evaluations).

Writes bench/results/paper_spiral.{json,md} and PNG figures in the spirit of
the paper's Figs. 5-7. Run: ``make bench`` or
``.venv/bin/python bench/paper_spiral.py``.
"""
from __future__ import annotations

import os

# One core, as the target says: no BLAS threads.
for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from cdpr_fk.kinetostatics import KinetostaticModel  # noqa: E402
from cdpr_fk.robot import load_robot, packaged_robot_path  # noqa: E402
from cdpr_fk.simulation import densify, simulate_path, spiral_path  # noqa: E402
from cdpr_fk.solvers import cold_start, make_solver  # noqa: E402
from cdpr_fk.ufknn import PAPER_SETTINGS  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
SOLVERS = {
    "ufknn": ("ufknn", {}),
    "ufknn_sgd": ("ufknn", {k: PAPER_SETTINGS[k] for k in
                            ("hidden_nodes", "optimizer", "learning_rate", "mu", "loss_threshold")}),
    "newton": ("newton", {}),
    "scipy_lm": ("lsq", {}),
}


def machine() -> str:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}; {os.cpu_count()} cores; Python {platform.python_version()}; numpy {np.__version__}"


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def run_solver(model, truth, name, max_seconds):
    kind, settings = SOLVERS[name]
    solver = make_solver(kind, model, **settings)
    wrench = (lambda k: None) if truth.protocol == "gravity" else (lambda k: truth.wrenches[k])
    first = solver.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0], wrench(0))
    rows = []
    storage = []   # (loss of the network's own prediction, loss of the previous solution)
    prev = np.concatenate([first.pose, first.tensions])
    started = time.perf_counter()
    for k in range(1, len(truth)):
        la = truth.undeformed_lengths[k]
        if kind == "ufknn":
            pred = solver.predict(la, wrench(k))
            storage.append((model.loss(pred[:6], pred[6:], la, wrench(k)),
                            model.loss(prev[:6], prev[6:], la, wrench(k))))
        t0 = time.perf_counter()
        res = solver.solve(la, wrench(k))
        elapsed = time.perf_counter() - t0
        if res.acceptable:
            prev = np.concatenate([res.pose, res.tensions])
        rows.append((elapsed, res.iterations, res.loss, res.converged,
                     np.linalg.norm(res.pose[:3] - truth.poses[k, :3]),
                     np.abs(wrap(res.pose[3:] - truth.poses[k, 3:])).max(),
                     np.abs(res.tensions - truth.tensions[k]),
                     np.abs(res.length_residuals)))
        if time.perf_counter() - started > max_seconds:
            break
    return rows, np.array(storage), first


FUSED = ("ufknn", "newton")   # solvers with a fused compiled entry (Solver.solve_into)


def time_solve_into(model, truth, name):
    """Median seconds of ``solve_into`` per waypoint of the dense gravity path (warm-started)."""
    kind, settings = SOLVERS[name]
    solver = make_solver(kind, model, **settings)
    solver.initialize(truth.poses[0], truth.tensions[0], truth.undeformed_lengths[0])
    entry, clock = solver.solve_into, time.perf_counter
    times = np.empty(len(truth) - 1)
    for k in range(1, len(truth)):
        t0 = clock()
        entry(truth.undeformed_lengths[k])
        times[k - 1] = clock() - t0
    return float(np.median(times))


def summarize(rows, n_total):
    t = np.array([r[0] for r in rows])
    ten = np.stack([r[6] for r in rows])
    length = np.stack([r[7] for r in rows])
    pos = np.array([r[4] for r in rows])
    return {
        "waypoints_solved": len(rows), "waypoints_total": n_total - 1,
        "converged_fraction": float(np.mean([r[3] for r in rows])),
        "median_ms": float(np.median(t) * 1e3), "p95_ms": float(np.percentile(t, 95) * 1e3),
        "iterations_median": float(np.median([r[1] for r in rows])),
        "loss_final_median": float(np.median([r[2] for r in rows])),
        "pos_err_mm_mean": float(np.mean(pos) * 1e3), "pos_err_mm_max": float(np.max(pos) * 1e3),
        "ori_err_deg_max": float(np.degrees(np.max([r[5] for r in rows]))),
        "ten_err_N_mean": float(np.mean(ten)), "ten_err_N_max": float(np.max(ten)),
        "len_err_mm_max": float(np.max(length) * 1e3),
    }


def figures(case, model, truth, per_solver, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name, rows in per_solver.items():
        idx = np.arange(1, len(rows) + 1)
        axes[0].semilogy(idx, [r[0] * 1e3 for r in rows], ".", ms=2, label=name)
        axes[1].semilogy(idx, [max(r[2], 1e-32) for r in rows], ".", ms=2, label=name)
    axes[0].set(xlabel="waypoint", ylabel="solve time [ms]", title="time per waypoint (cf. Fig. 5a)")
    axes[1].set(xlabel="waypoint", ylabel="final loss (eq. 10)", title="optimization objective (cf. Fig. 5b)")
    axes[0].legend()
    fig.suptitle(case)
    fig.tight_layout()
    fig.savefig(out / f"{case.replace('/', '_')}_time_loss.png", dpi=110)
    plt.close(fig)
    m = model.num_cables
    for key, label, scale, fname in ((7, "cable length error [mm] (cf. Fig. 6)", 1e3, "length_errors"),
                                     (6, "tension error [N] (cf. Fig. 7)", 1.0, "tension_errors")):
        fig, axes = plt.subplots(1, m, figsize=(3.2 * m, 3.2), sharey=True)
        for i in range(m):
            for name, rows in per_solver.items():
                axes[i].semilogy([max(r[key][i] * scale, 1e-16) for r in rows], ".", ms=2, label=name)
            axes[i].set(title=model.robot.cable_names[i], xlabel="waypoint")
        axes[0].set_ylabel(label)
        axes[0].legend(fontsize=7)
        fig.suptitle(case)
        fig.tight_layout()
        fig.savefig(out / f"{case.replace('/', '_')}_{fname}.png", dpi=110)
        plt.close(fig)


def model_evaluation_cost(repeats: int = 20000) -> dict:
    """Median cost (us) of one compiled model evaluation with Jacobian, straight vs pulley.

    The CRAFT-like robot without and with its swivel pulleys, at the centre of
    the spiral, interleaved in blocks so that a busy neighbour slows both alike.
    """
    from cdpr_fk.kinetostatics import evaluate_kernel

    out = {}
    setups = {}
    for name in ("craft_like_4c", "craft_like_4c_pulley"):
        model = KinetostaticModel(load_robot(packaged_robot_path(name)))
        pose = spiral_path(model, n=3)[1]
        t = np.full(model.num_cables, 20.0)
        la = model.undeformed_lengths(pose, t)
        wrench_n, use_com = model.wrench_input(None)
        m = model.num_cables
        res, jac = np.empty(m + 6), np.empty((m + 6, m + 6))
        args = (pose, t, la, wrench_n, use_com, model.params, True, res, jac)
        evaluate_kernel(*args)
        _evaluate_many(10, *args)
        setups[name] = args
        out[name] = []
    inner = {name: [] for name in setups}
    for _ in range(10):
        for name, args in setups.items():
            t0 = time.perf_counter()
            for _ in range(repeats // 10):
                evaluate_kernel(*args)
            out[name].append((time.perf_counter() - t0) / (repeats // 10) * 1e6)
            t0 = time.perf_counter()
            _evaluate_many(repeats, *args)
            inner[name].append((time.perf_counter() - t0) / repeats * 1e6)
    return {"straight_us": float(np.median(out["craft_like_4c"])),
            "pulley_us": float(np.median(out["craft_like_4c_pulley"])),
            "straight_compiled_loop_us": float(np.median(inner["craft_like_4c"])),
            "pulley_compiled_loop_us": float(np.median(inner["craft_like_4c_pulley"]))}


def _evaluate_many(n, *args):
    """``n`` model evaluations from compiled code (no Python call per evaluation)."""
    global _EVALUATE_MANY
    if _EVALUATE_MANY is None:
        from numba import njit

        from cdpr_fk.kinetostatics import evaluate_kernel

        @njit(cache=False)
        def loop(n, pose, t, la, wrench_n, use_com, params, want_jacobian, res, jac):
            total = 0
            for _ in range(n):
                total += evaluate_kernel(pose, t, la, wrench_n, use_com, params, want_jacobian,
                                         res, jac)
            return total

        _EVALUATE_MANY = loop
    return _EVALUATE_MANY(n, *args)


_EVALUATE_MANY = None


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robot", default=str(packaged_robot_path("craft_like_4c")),
                        help="robot file or packaged robot name (e.g. craft_like_4c_pulley)")
    parser.add_argument("--speed", type=float, default=0.25, help="m/s along the dense path")
    parser.add_argument("--rate", type=float, default=1000.0, help="Hz of the dense path")
    parser.add_argument("--max-seconds", type=float, default=120.0,
                        help="stop a solver on a path after this long (reported as waypoints_solved)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="timing repeats of the dense gravity path for the speed-up")
    parser.add_argument("--out", default=str(RESULTS))
    args = parser.parse_args(argv)
    if not args.robot.endswith((".yaml", ".yml")) and not Path(args.robot).exists():
        args.robot = str(packaged_robot_path(args.robot))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model = KinetostaticModel(load_robot(args.robot))
    waypoints = spiral_path(model, n=50)
    paths = {"spiral_50": waypoints, "dense_1khz": densify(waypoints, args.rate, args.speed)}
    results = {"machine": machine(),
               "command": "python bench/paper_spiral.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "robot": Path(args.robot).name, "dense_path": {"rate_hz": args.rate, "speed_m_s": args.speed,
                                                               "waypoints": len(paths["dense_1khz"])},
               "solvers": {}, "cases": {}, "model_storage": {},
               "model_evaluation_us": model_evaluation_cost()}
    print("model evaluation (residuals + Jacobian), us:", results["model_evaluation_us"], flush=True)
    for path_name, wps in paths.items():
        for protocol in ("gravity", "fixed_tension"):
            case = f"{path_name}/{protocol}"
            truth = simulate_path(model, wps, protocol=protocol, check_stability=path_name == "spiral_50")
            assert truth.in_limits.all(), f"{case}: ground truth leaves the tension limits"
            per_solver = {}
            results["cases"][case] = {}
            for name in SOLVERS:
                rows, storage, _ = run_solver(model, truth, name, args.max_seconds)
                per_solver[name] = rows
                results["cases"][case][name] = summarize(rows, len(truth))
                if len(storage):
                    better = storage[:, 0] < storage[:, 1]
                    results["model_storage"].setdefault(case, {})[name] = {
                        "prediction_loss_median": float(np.median(storage[:, 0])),
                        "previous_solution_loss_median": float(np.median(storage[:, 1])),
                        "prediction_better_fraction": float(np.mean(better))}
                s = results["cases"][case][name]
                print(f"{case:28s} {name:10s} median {s['median_ms']:8.3f} ms  it {s['iterations_median']:6.0f}"
                      f"  pos max {s['pos_err_mm_max']:.2e} mm  ten max {s['ten_err_N_max']:.2e} N"
                      f"  ({s['waypoints_solved']}/{s['waypoints_total']})", flush=True)
            figures(case, model, truth, per_solver, out)
    results["solvers"] = results["cases"]["dense_1khz/gravity"]
    # Speed-up: the neighbours of a shared machine slow down whichever solver
    # happens to run at that moment, so the dense gravity path is timed again
    # --repeats times with the solvers interleaved, and the ratio reported per
    # repeat and as the median of those.
    truth = simulate_path(model, paths["dense_1khz"], check_stability=False)
    # "<solver>.solve_into": the same solves through the one compiled call per
    # message that fk_node makes (results in preallocated buffers, no FKResult).
    repeats = []
    for _ in range(args.repeats):
        medians = {name: float(np.median([r[0] for r in run_solver(model, truth, name, args.max_seconds)[0]]))
                   for name in SOLVERS}
        for name in FUSED:
            medians[f"{name}.solve_into"] = time_solve_into(model, truth, name)
        repeats.append({n: medians["scipy_lm"] / medians[n] for n in medians})
    results["speedup_vs_scipy_lm_repeats"] = repeats
    results["speedup_vs_scipy_lm"] = {n: float(np.median([r[n] for r in repeats])) for n in repeats[0]}
    # cold start (no initial pose) on the 50 spiral poses
    truth = simulate_path(model, waypoints)
    times, errors = [], []
    for k in range(len(truth)):
        t0 = time.perf_counter()
        res = cold_start(model, truth.undeformed_lengths[k])
        times.append(time.perf_counter() - t0)
        errors.append(np.linalg.norm(res.pose[:3] - truth.poses[k, :3]) if res.acceptable else np.inf)
    results["cold_start"] = {"median_ms": float(np.median(times) * 1e3), "max_ms": float(np.max(times) * 1e3),
                             "pos_err_mm_max": float(np.max(errors) * 1e3), "poses": len(truth)}
    (out / "paper_spiral.json").write_text(json.dumps(results, indent=2) + "\n")
    (out / "paper_spiral.md").write_text(markdown(results))
    print(markdown(results))


def markdown(results) -> str:
    lines = [f"# Paper spiral benchmark\n", f"Command: `{results['command']}`  ", f"Machine: {results['machine']}\n"]
    cols = ["median_ms", "p95_ms", "iterations_median", "loss_final_median", "pos_err_mm_mean", "pos_err_mm_max",
            "ori_err_deg_max", "ten_err_N_mean", "ten_err_N_max", "len_err_mm_max", "converged_fraction"]
    for case, solvers in results["cases"].items():
        lines.append(f"\n## {case}\n")
        lines.append("| solver | waypoints | " + " | ".join(cols) + " |")
        lines.append("|---" * (len(cols) + 2) + "|")
        for name, s in solvers.items():
            lines.append(f"| {name} | {s['waypoints_solved']}/{s['waypoints_total']} | "
                         + " | ".join(f"{s[c]:.3g}" for c in cols) + " |")
    if "model_evaluation_us" in results:
        ev = results["model_evaluation_us"]
        lines.append(f"\nRobot: {results['robot']}. One compiled model evaluation (residuals and "
                     f"Jacobian, python call included): straight CRAFT-like {ev['straight_us']:.2f} us, "
                     f"with pulleys {ev['pulley_us']:.2f} us; from compiled code (no Python call) "
                     f"{ev.get('straight_compiled_loop_us', float('nan')):.2f} us and "
                     f"{ev.get('pulley_compiled_loop_us', float('nan')):.2f} us.\n")
    lines.append("\n## Speed-up over scipy_lm (dense 1 kHz path, gravity)\n")
    lines.append("Ratio of median solve times, median over interleaved repeats (each repeat in brackets). "
                 "`<solver>` is `solve()` (an FKResult per waypoint); `<solver>.solve_into` is the same solve "
                 "through the one compiled call per message that fk_node makes (results in preallocated "
                 "buffers).\n")
    for n, v in results["speedup_vs_scipy_lm"].items():
        each = ", ".join(f"{r[n]:.1f}" for r in results["speedup_vs_scipy_lm_repeats"])
        lines.append(f"- {n}: {v:.1f}x ({each})")
    lines.append("\n## Does the network store a model? (loss before any update at the next waypoint)\n")
    lines.append("| case | solver | network prediction (median) | previous solution (median) | prediction better |")
    lines.append("|---|---|---|---|---|")
    for case, d in results["model_storage"].items():
        for n, s in d.items():
            lines.append(f"| {case} | {n} | {s['prediction_loss_median']:.3g} | {s['previous_solution_loss_median']:.3g}"
                         f" | {100 * s['prediction_better_fraction']:.0f} % |")
    c = results["cold_start"]
    lines.append(f"\n## Cold start\n\n{c['poses']} spiral poses, no initial pose: median {c['median_ms']:.1f} ms, "
                 f"max {c['max_ms']:.1f} ms, position error max {c['pos_err_mm_max']:.2e} mm.\n")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
