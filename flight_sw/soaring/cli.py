"""``python -m flight_sw plan`` and ``python -m flight_sw bench-plan``: the onboard planner on the ground.

``plan --gradient B`` plans the maximum-gain cycle at ``dW/dh = B`` [1/s];
``plan --min-gradient`` the energy-neutral cycle at the smallest gradient. The airframe is
the flight software's ``AF_*`` parameters, the planner's the ``PL_*`` ones (override with
``--param NAME=VALUE``), the atmosphere the paper's (density 0.0137 kg/m^3, g 3.72 m/s^2;
``--density``, ``--gravity``). ``--json`` prints one object (:meth:`Cycle.summary`);
``--plot DIR`` writes the equivalents of the paper's Figures 9–11 and a table (markdown,
CSV, JSON) for the paper's gradients 0.015, 0.019 and 0.023 1/s.

``bench-plan`` measures median wall times of cold plans (the whole default procedure) and
warm-started plans (from the solution at a gradient 2 % higher) for N = 50, 100, 200, and
of the minimum-gradient plan, each with the result it reached.

Exit status: 0 planned and converged, 1 not converged, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

__all__ = ["bench_cli", "plan_cli"]

PAPER_GRADIENTS_PER_S = (0.015, 0.019, 0.023)  # paper, "Numerical results"
PAPER_DENSITY_KG_M3 = 0.0137                    # examples/scenarios/paper_shear.toml
PAPER_G_M_S2 = 3.72
TABLE_KEYS = ("gradient_per_s", "converged", "energy_gain_J", "mean_power_W", "period_s", "climb_s", "h_max_m",
              "va_min_m_s", "va_max_m_s", "load_factor_max", "phi_max_abs_deg", "drift_x_m", "drift_y_m",
              "iterations", "solve_s")


def _fail(message: str):
    """Bad arguments: a clear message and exit status 2 (as argparse does)."""
    print(f"flight_sw plan: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def _store(pairs: list[str]):
    from flight_sw.app import all_params
    from flight_sw.params import ParamError, ParamStore

    overrides = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep:
            _fail(f"--param wants NAME=VALUE, got {pair!r}")
        try:
            overrides[name.strip().upper()] = float(value)
        except ValueError:
            _fail(f"--param {name}: not a number: {value!r}")
    try:
        return ParamStore(all_params(), overrides)
    except ParamError as exc:
        _fail(str(exc))


def _setup(args: argparse.Namespace):
    from flight_sw.soaring.planner import PlanOptions
    from flight_sw.soaring.pointmass import PointMass

    store = _store(args.param)
    model = PointMass.from_params(store, args.density, args.gravity)
    overrides = {}
    if args.nodes is not None:
        overrides["nodes"] = args.nodes
    if args.phi_max_deg is not None:
        overrides["phi_max"] = math.radians(args.phi_max_deg)
    if getattr(args, "imaging", False):
        overrides["imaging"] = True
    if getattr(args, "objective", None):
        overrides["objective"] = args.objective
    try:
        options = PlanOptions.from_params(store, **overrides)
    except ValueError as exc:
        _fail(str(exc))
    return model, options


def _positive(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--nodes", type=int, default=None, help="collocation intervals (even; default PL_NODES)")
    parser.add_argument("--phi-max-deg", type=float, default=None, help="bank limit [deg] (default PL_PHI_MAX, 60)")
    parser.add_argument("--density", type=_positive, default=PAPER_DENSITY_KG_M3, help="air density [kg/m^3]")
    parser.add_argument("--gravity", type=_positive, default=PAPER_G_M_S2, help="gravity [m/s^2]")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="override a flight-software parameter (AF_*, PL_*), validated against its range")


# =========================================================================================
# plan
# =========================================================================================


def plan_cli(argv: list[str], prog: str = "python -m flight_sw plan") -> int:
    from flight_sw.soaring.planner import plan_cycle, plan_min_gradient

    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--gradient", type=_positive, help="wind gradient dW/dh [1/s], e.g. 0.019")
    what.add_argument("--min-gradient", action="store_true", help="the energy-neutral cycle at the smallest gradient")
    _common(parser)
    parser.add_argument("--imaging", action="store_true",
                        help="bound bank and body rates during the imaging window around the top (PL_IMG_*)")
    parser.add_argument("--objective", choices=("gain", "rate"), default=None,
                        help="energy gain per cycle (default) or mean gain per second")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--arrays", action="store_true", help="with --json: add the collocation-point arrays")
    parser.add_argument("--plot", type=Path, default=None, metavar="DIR",
                        help="write Figures 9-11 equivalents and a table for 0.015, 0.019, 0.023 1/s")
    args = parser.parse_args(argv)
    model, options = _setup(args)
    if args.min_gradient:
        cycle = plan_min_gradient(model, options)
    else:
        cycle = plan_cycle(model, args.gradient, options)
    if args.json:
        print(cycle.to_json(arrays=args.arrays))
    else:
        _print_cycle(cycle)
    if args.plot is not None:
        written = write_plots(model, options, args.plot, cycle)
        if not args.json:
            for path in written:
                print(f"wrote {path}")
    return 0 if cycle.converged else 1


def _print_cycle(c) -> None:
    s = c.summary()
    what = "minimum-gradient (energy-neutral) cycle" if c.objective == "min_gradient" else "maximum-gain cycle"
    print(f"{what} at dW/dh {c.beta:.5f} 1/s: {'converged' if c.converged else 'NOT converged'} ({c.status}), "
          f"{c.nodes} intervals, {c.iterations} iterations, {c.solve_s:.2f} s")
    print(f"  energy gain {c.energy_gain_J:+.1f} J per cycle ({s['mean_power_W']:+.2f} W), period {c.period_s:.1f} s "
          f"(climb {c.climb_s:.1f} s)")
    print(f"  altitude {s['h_min_m']:.0f}-{c.h_max_m:.0f} m, airspeed {c.va_min_m_s:.1f}-{c.va_max_m_s:.1f} m/s, "
          f"load factor <= {c.load_factor_max:.2f}, |bank| <= {s['phi_max_abs_deg']:.1f} deg")
    print(f"  drift per cycle: {s['drift_x_m']:+.0f} m downwind, {s['drift_y_m']:+.0f} m across")
    if c.imaging_window_s:
        print(f"  imaging window {c.imaging_window_s[0]:.1f}-{c.imaging_window_s[1]:.1f} s")


def write_plots(model, options, out_dir: Path, extra=None) -> list[Path]:
    """Figures 9–11 equivalents and the table for the paper's gradients (plus ``extra``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from flight_sw.soaring.planner import plan_cycle

    out_dir.mkdir(parents=True, exist_ok=True)
    cycles = {beta: plan_cycle(model, beta, options) for beta in PAPER_GRADIENTS_PER_S}
    rows = [cycles[b] for b in PAPER_GRADIENTS_PER_S]
    if extra is not None and all(abs(extra.beta - c.beta) > 1e-9 or extra.objective != c.objective for c in rows):
        rows.append(extra)
    colors = {0.015: "tab:blue", 0.019: "tab:orange", 0.023: "tab:green"}
    written = []

    fig = plt.figure(figsize=(12, 5))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    for c in rows:
        col = colors.get(round(c.beta, 6), "tab:red")
        label = f"{c.beta:.4f} 1/s" + (" (min)" if c.objective == "min_gradient" else "")
        ax3.plot(c.x, c.y, c.h, color=col, label=label)
        ax2.plot(c.t, c.h, color=col, label=label)
    ax3.set_xlabel("x downwind [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("h [m]")
    ax3.set_title("Trajectories (ground frame, NED x/y)")
    ax3.legend()
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("altitude h [m]")
    ax2.set_title("Altitude against time")
    ax2.grid(True)
    fig.suptitle("Dynamic-soaring cycles at the paper's wind gradients (cf. paper Fig. 9)")
    written.append(_save(fig, out_dir / "fig9_trajectories.png"))

    fig, ax = plt.subplots(figsize=(8, 5))
    for c in rows:
        col = colors.get(round(c.beta, 6), "tab:red")
        ax.plot(c.t, c.energy_j / 1e3, color=col, label=f"{c.beta:.4f} 1/s: {c.energy_gain_J:+.0f} J")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("total energy m g h + m Va^2/2 [kJ]")
    ax.set_title("Total energy over one cycle (cf. paper Fig. 10)")
    ax.grid(True)
    ax.legend()
    written.append(_save(fig, out_dir / "fig10_energy.png"))

    focus = extra if extra is not None else cycles[0.019]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    axes[0].plot(focus.t, [math.degrees(v) for v in focus.phi], label="bank phi")
    axes[0].axhline(math.degrees(options.phi_max), color="grey", ls=":")
    axes[0].axhline(-math.degrees(options.phi_max), color="grey", ls=":")
    axes[0].set_ylabel("roll [deg]")
    axes[1].plot(focus.t, [math.degrees(v) for v in focus.psi], label="heading psi")
    axes[1].set_ylabel("yaw (air heading) [deg]")
    axes[2].plot(focus.t, focus.h)
    axes[2].set_ylabel("altitude [m]")
    axes[2].set_xlabel("t [s]")
    if focus.imaging_window_s:
        for ax in axes:
            ax.axvspan(*focus.imaging_window_s, color="tab:green", alpha=0.15)
    for ax in axes:
        ax.grid(True)
    fig.suptitle(f"Flight angles and altitude at dW/dh = {focus.beta:.4f} 1/s (cf. paper Fig. 11)")
    written.append(_save(fig, out_dir / "fig11_angles.png"))

    table = [{k: c.summary()[k] for k in TABLE_KEYS} | {"objective": c.objective} for c in rows]
    (out_dir / "table.json").write_text(json.dumps(table, indent=1) + "\n")
    with open(out_dir / "table.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    lines = ["| dW/dh [1/s] | objective | converged | gain [J] | mean [W] | period [s] | h max [m] | Va [m/s] "
             "| n max | abs bank max [deg] |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in table:
        lines.append(f"| {r['gradient_per_s']:.4f} | {r['objective']} | {r['converged']} | {r['energy_gain_J']:+.0f} "
                     f"| {r['mean_power_W']:+.1f} | {r['period_s']:.1f} | {r['h_max_m']:.0f} "
                     f"| {r['va_min_m_s']:.1f}-{r['va_max_m_s']:.1f} | {r['load_factor_max']:.2f} "
                     f"| {r['phi_max_abs_deg']:.1f} |")
    (out_dir / "table.md").write_text("\n".join(lines) + "\n")
    written += [out_dir / "table.md", out_dir / "table.csv", out_dir / "table.json"]
    return written


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


# =========================================================================================
# bench-plan
# =========================================================================================


def _timed(fn, repeats: int):
    walls, last = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        last = fn()
        walls.append(time.perf_counter() - t0)
    return statistics.median(walls), walls, last


def _result(c) -> dict:
    return {"converged": c.converged, "energy_gain_J": round(c.energy_gain_J, 3), "gradient_per_s": c.beta,
            "period_s": round(c.period_s, 3), "iterations": c.iterations, "start": c.start}


def bench_cli(argv: list[str], prog: str = "python -m flight_sw bench-plan") -> int:
    import casadi

    from flight_sw.soaring.planner import plan_cycle, plan_min_gradient

    parser = argparse.ArgumentParser(prog=prog, description="planner solve times")
    parser.add_argument("--gradient", type=_positive, default=0.019, help="wind gradient of the cycles [1/s]")
    parser.add_argument("--repeats", type=int, default=5, help="solves to take the median of")
    parser.add_argument("--node-counts", default="50,100,200", help="comma-separated N")
    parser.add_argument("--density", type=_positive, default=PAPER_DENSITY_KG_M3)
    parser.add_argument("--gravity", type=_positive, default=PAPER_G_M_S2)
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        counts = [int(v) for v in args.node_counts.split(",") if v.strip()]
    except ValueError:
        parser.error(f"--node-counts wants integers, got {args.node_counts!r}")
    if args.repeats <= 0 or not counts or any(n < 4 or n % 2 for n in counts):
        parser.error("--repeats must be > 0 and every N an even number >= 4")
    from dataclasses import replace

    from flight_sw.soaring.planner import PlanOptions
    from flight_sw.soaring.pointmass import PointMass

    store = _store(args.param)
    model = PointMass.from_params(store, args.density, args.gravity)
    base = PlanOptions.from_params(store)
    beta, neighbour = args.gradient, args.gradient * 1.02
    report = {
        "benchmark": "plan",
        "command": "sailplane bench plan --json" + (f" --repeats {args.repeats}" if args.repeats != 5 else ""),
        "gradient_per_s": beta,
        "warm_from_gradient_per_s": neighbour,
        "repeats": args.repeats,
        "casadi": casadi.CasadiMeta.version(),
        "linear_solver": "mumps",
        "cpus": os.cpu_count(),
        "nodes": {},
    }
    for n in counts:
        opts = replace(base, nodes=n)
        t0 = time.perf_counter()
        first = plan_cycle(model, beta, opts)  # builds the NLPs (cached afterwards)
        first_s = time.perf_counter() - t0
        cold_s, cold_all, cold = _timed(lambda: plan_cycle(model, beta, opts), args.repeats)
        guess = plan_cycle(model, neighbour, opts)
        plan_cycle(model, beta, opts, guess=guess)  # builds the warm-start solver
        warm_s, warm_all, warm = _timed(lambda: plan_cycle(model, beta, opts, guess=guess), args.repeats)
        report["nodes"][str(n)] = {
            "first_call_s": round(first_s, 4), "first_call_converged": first.converged,
            "cold_median_s": round(cold_s, 4), "cold_s": [round(v, 4) for v in cold_all], "cold": _result(cold),
            "warm_median_s": round(warm_s, 4), "warm_s": [round(v, 4) for v in warm_all], "warm": _result(warm),
        }
    n_min = 100 if 100 in counts else counts[0]
    opts = replace(base, nodes=n_min)
    plan_min_gradient(model, opts)  # build
    mg_s, mg_all, mg = _timed(lambda: plan_min_gradient(model, opts), args.repeats)
    near = plan_cycle(model, beta, opts)
    mgw_s, mgw_all, mgw = _timed(lambda: plan_min_gradient(model, opts, guess=near), args.repeats)
    report["min_gradient"] = {"nodes": n_min, "cold_median_s": round(mg_s, 4), "cold": _result(mg),
                              "from_cycle_median_s": round(mgw_s, 4), "from_cycle_gradient_per_s": beta,
                              "from_cycle": _result(mgw)}
    if "100" in report["nodes"]:
        r100 = report["nodes"]["100"]
        report["goals_n100"] = {"cold_le_1s": r100["cold_median_s"] <= 1.0,
                                "warm_le_0_2s": r100["warm_median_s"] <= 0.2}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"planner at dW/dh {beta} 1/s, median of {args.repeats} (casadi {casadi.CasadiMeta.version()}, IPOPT + MUMPS):")
        for n, r in report["nodes"].items():
            print(f"  N={n:>4}: cold {r['cold_median_s']:.3f} s ({r['cold']['iterations']} it, gain "
                  f"{r['cold']['energy_gain_J']:+.1f} J), warm {r['warm_median_s']:.3f} s "
                  f"({r['warm']['iterations']} it, gain {r['warm']['energy_gain_J']:+.1f} J), "
                  f"first call {r['first_call_s']:.2f} s")
        m = report["min_gradient"]
        print(f"  beta_min (N={n_min}): cold {m['cold_median_s']:.3f} s -> {m['cold']['gradient_per_s']:.5f} 1/s; "
              f"from the {beta} cycle {m['from_cycle_median_s']:.3f} s")
    ok = all(r["cold"]["converged"] and r["warm"]["converged"] for r in report["nodes"].values())
    return 0 if ok and mg.converged else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(plan_cli(sys.argv[1:]))
