#!/usr/bin/env python3
"""Benchmark the plant: µs per 20 kHz substep, the real-time factor of `hil sim`, the same cycle in C.

Usage: ``python tools/bench_plant.py [--cycles 20000] [--repeat 15] [--no-c]``

Rows printed:

- ``numba compile (cold)``: first ``Plant.step_cycle`` in a fresh process with an empty numba cache
  (``NUMBA_CACHE_DIR`` pointed at a temporary directory), i.e. what a first run on a new machine pays;
  ``numba cache load``: the same with the project's warm cache. Both exclude the interpreter start and
  the imports.
- ``Plant.step_cycle``: the Python wrapper + numba kernel, as ``hil sim`` and the plant daemon call it,
  ``--cycles`` cycles of a closed speed loop (a P controller in Python), divided by the substeps per cycle
  (20 = 10 current-loop steps x 2 exact electrical substeps at the defaults).
- ``numba kernel only``: ``run_cycle`` called from a jitted loop (no Python per cycle), the figure to put
  next to C.
- ``C (gcc -O2)``: the same cycle (current PI with decoupling and clamping anti-windup, d-first voltage limit,
  exact 2x2 electrical step, trapezoidal torque, exact shaft step, the energy integrals) written in C in this
  file, compiled at benchmark time with gcc, same P loop, same inputs; its final state is compared with the
  numba plant's (they must agree to ~1e-9: same algorithm, same IEEE doubles, different libm).
- ``simulate(paper-load-step)``: the whole in-process lock-step run (plant node, controller, the DBC frame
  quantisation) for each controller, ``--repeat`` runs each after one warm-up; real-time factor = simulated
  seconds per wall second, median and p90. Target: >= 50x.

The VM is shared: the load average at start and end is printed, and every figure is a median (p90 where
given) of repeated runs. A loaded VM (other engineers' RT daemons, spinners) slows everything here by 2-20x.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PY = sys.executable

C_SOURCE = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

typedef struct { double rs, ld, lq, flux, pp, j, b, vmax, imax, kpd, kid, kpq, kiq, ld0, lq0, flux0;
                 int decouple; double ts_cur, h; int n_cur, n_sub; } P;
typedef struct { double id, iq, w, vd, vq, integ_d, integ_q, te, tl, vlim, e_in, e_cu, e_shaft, e_fric,
                 e_load, t; } X;

static void limit_voltage(double vd_u, double vq_u, double vmax, double *vd, double *vq, int *lim) {
    if (vd_u * vd_u + vq_u * vq_u <= vmax * vmax) { *vd = vd_u; *vq = vq_u; *lim = 0; return; }
    double d = fmin(fmax(vd_u, -vmax), vmax);
    double room = sqrt(fmax(vmax * vmax - d * d, 0.0));
    *vd = d; *vq = fmin(fmax(vq_u, -room), room); *lim = 1;
}

static void electrical_step(double i_d, double i_q, double v_d, double v_q, double w_e, const P *p,
                            double *id1, double *iq1) {
    double a11 = -p->rs / p->ld, a12 = w_e * p->lq / p->ld, a21 = -w_e * p->ld / p->lq, a22 = -p->rs / p->lq;
    double b1 = v_d / p->ld, b2 = (v_q - w_e * p->flux) / p->lq;
    double mu = 0.5 * (a11 + a22), det = a11 * a22 - a12 * a21, q2 = mu * mu - det, c, sn, w;
    double h = p->h;
    if (q2 < -1e-12) { w = sqrt(-q2); c = cos(w * h); sn = sin(w * h) / w; }
    else if (q2 > 1e-12) { w = sqrt(q2); c = cosh(w * h); sn = sinh(w * h) / w; }
    else { c = 1.0; sn = h; }
    double em = exp(mu * h);
    double p11 = em * (c + sn * (a11 - mu)), p12 = em * sn * a12, p21 = em * sn * a21;
    double p22 = em * (c + sn * (a22 - mu));
    double f1 = (p11 - 1.0) * b1 + p12 * b2, f2 = p21 * b1 + (p22 - 1.0) * b2;
    double g1 = (a22 * f1 - a12 * f2) / det, g2 = (-a21 * f1 + a11 * f2) / det;
    *id1 = p11 * i_d + p12 * i_q + g1; *iq1 = p21 * i_d + p22 * i_q + g2;
}

static double torque(double i_d, double i_q, const P *p) {
    return 1.5 * p->pp * (p->flux * i_q + (p->ld - p->lq) * i_d * i_q);
}

static double shaft_step(double w, double net, double j, double b, double h) {
    if (b <= 0.0) return w + h * net / j;
    double decay = exp(-b * h / j);
    return w * decay + (net / b) * (1.0 - decay);
}

static void run_cycle(X *x, const P *p, double iq_ref, double id_ref, double tl) {
    double idr = fmin(fmax(id_ref, -p->imax), p->imax);
    double room = sqrt(fmax(p->imax * p->imax - idr * idr, 0.0));
    double iqr = fmin(fmax(iq_ref, -room), room);
    double i_d = x->id, i_q = x->iq, w = x->w, vd_app = x->vd, vq_app = x->vq;
    double integ_d = x->integ_d, integ_q = x->integ_q, te_sum = 0.0, tl_sum = 0.0, h = p->h;
    int n_lim = 0;
    for (int n = 0; n < p->n_cur; n++) {
        double w_e = p->pp * w, e_d = idr - i_d, e_q = iqr - i_q, ff_d = 0.0, ff_q = 0.0;
        if (p->decouple) { ff_d = -w_e * p->lq0 * i_q; ff_q = w_e * (p->ld0 * i_d + p->flux0); }
        double new_d = integ_d + p->kid * p->ts_cur * e_d, new_q = integ_q + p->kiq * p->ts_cur * e_q;
        double vd_u = p->kpd * e_d + new_d + ff_d, vq_u = p->kpq * e_q + new_q + ff_q, vd_new, vq_new;
        int lim;
        limit_voltage(vd_u, vq_u, p->vmax, &vd_new, &vq_new, &lim);
        /* clamping anti-windup: an axis whose output was cut keeps its integrator if integrating pushes on */
        if (vd_new != vd_u && (vd_u - vd_new) * e_d > 0.0) new_d = integ_d;
        if (vq_new != vq_u && (vq_u - vq_new) * e_q > 0.0) new_q = integ_q;
        integ_d = new_d; integ_q = new_q;
        if (lim) n_lim++;
        for (int s = 0; s < p->n_sub; s++) {
            double id1, iq1;
            electrical_step(i_d, i_q, vd_app, vq_app, p->pp * w, p, &id1, &iq1);
            double te = 0.5 * (torque(i_d, i_q, p) + torque(id1, iq1, p));
            double w1 = shaft_step(w, te - tl, p->j, p->b, h);
            double w_avg = 0.5 * (w + w1);
            x->e_in += 1.5 * h * 0.5 * (vd_app * (i_d + id1) + vq_app * (i_q + iq1));
            x->e_cu += 1.5 * p->rs * h * 0.5 * (i_d * i_d + i_q * i_q + id1 * id1 + iq1 * iq1);
            x->e_shaft += te * w_avg * h;
            x->e_fric += p->b * w_avg * w_avg * h;
            x->e_load += tl * w_avg * h;
            te_sum += te; tl_sum += tl;
            i_d = id1; i_q = iq1; w = w1;
        }
        vd_app = vd_new; vq_app = vq_new;
    }
    x->id = i_d; x->iq = i_q; x->w = w; x->vd = vd_app; x->vq = vq_app;
    x->integ_d = integ_d; x->integ_q = integ_q;
    x->te = te_sum / (p->n_cur * p->n_sub); x->tl = tl_sum / (p->n_cur * p->n_sub);
    x->vlim = (double)n_lim / p->n_cur; x->t += p->n_cur * p->n_sub * h;
}

int main(int argc, char **argv) {
    /* argv: cycles, repeats, then the parameters in P's order, then w_ref, kp, tl */
    int cycles = atoi(argv[1]), repeats = atoi(argv[2]);
    double v[32];
    for (int i = 0; i < 24; i++) v[i] = atof(argv[3 + i]);
    P p = {v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9], v[10], v[11], v[12], v[13], v[14],
           v[15], (int)v[16], v[17], v[18], (int)v[19], (int)v[20]};
    double w_ref = v[21], kp = v[22], tl = v[23];
    double best = 1e30, sum = 0.0; X x;
    for (int r = 0; r < repeats; r++) {
        X z = {0}; x = z;
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (int k = 0; k < cycles; k++) {
            double u = kp * (w_ref - x.w);
            u = fmin(fmax(u, -p.imax), p.imax);
            run_cycle(&x, &p, u, 0.0, tl);
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        double dt = (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec);
        if (dt < best) best = dt;
        sum += dt;
    }
    printf("%.17g %.17g %.17g %.17g %.17g %.17g\n", best, sum / repeats, x.w, x.iq, x.id, x.e_in);
    return 0;
}
"""


def loadavg() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


# ------------------------------------------------------------------------------------- compile time
COMPILE_SNIPPET = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {root!r})
    from hil.config import load_plant_config
    from hil.plant.system import Plant
    p = Plant(load_plant_config(), "bench")
    t0 = time.perf_counter()
    p.step_cycle(1.0, 0.0, True, 0.0, 0.0)
    print(time.perf_counter() - t0)
""")


def first_call_s(cache_dir: str | None) -> float:
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run([PY, "-c", COMPILE_SNIPPET.format(root=str(ROOT))], env=env, check=True,
                         capture_output=True, text=True, timeout=600)
    return float(out.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------ plant timing
W_REF = 3000.0 * np.pi / 30.0
KP = 20.0
TL = 40.0


def p_loop_python(cycles: int):
    from hil.config import load_plant_config
    from hil.plant.system import Plant

    cfg = load_plant_config()
    plant = Plant(cfg, "bench")
    imax = cfg.inverter.i_max_a
    step = plant.step_cycle
    x = plant.x
    t0 = time.perf_counter()
    for _ in range(cycles):
        u = KP * (W_REF - x[2])
        u = imax if u > imax else (-imax if u < -imax else u)
        step(u, 0.0, True, TL, 0.0)
    return time.perf_counter() - t0, plant


def kernel_loop(cycles: int) -> tuple[float, np.ndarray]:
    from numba import njit

    from hil.config import load_plant_config
    from hil.plant.loads import U_TORQUE
    from hil.plant.system import X_W, Plant, run_cycle

    @njit(cache=False)
    def loop(x, machine, drive, load, inputs, n, w_ref, kp, imax):
        for _ in range(n):
            u = kp * (w_ref - x[X_W])
            u = min(max(u, -imax), imax)
            run_cycle(x, machine, drive, load, u, 0.0, True, inputs)

    cfg = load_plant_config()
    plant = Plant(cfg, "bench")
    plant.u[U_TORQUE] = TL
    groups = (plant.machine, plant.drive, plant.load_params, plant.u)
    loop(plant.x.copy(), *groups, 10, W_REF, KP, cfg.inverter.i_max_a)  # compile
    t0 = time.perf_counter()
    loop(plant.x, *groups, cycles, W_REF, KP, cfg.inverter.i_max_a)
    return time.perf_counter() - t0, plant.x


def c_loop(cycles: int, repeats: int, workdir: Path) -> tuple[float, float, list[float]] | str:
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        return "no C compiler on PATH"
    from hil.config import load_plant_config
    from hil.plant import system as s

    src = workdir / "plant_cycle.c"
    exe = workdir / "plant_cycle"
    src.write_text(C_SOURCE, encoding="utf-8")
    res = subprocess.run([gcc, "-O2", "-std=c99", "-D_POSIX_C_SOURCE=199309L", "-o", str(exe), str(src),
                          "-lm"], capture_output=True, text=True)
    if res.returncode != 0:
        return f"gcc failed: {res.stderr.strip().splitlines()[-1] if res.stderr else res.returncode}"
    cfg = load_plant_config()
    plant = s.Plant(cfg, "bench")
    m, d = plant.machine[0], plant.drive[0]
    values = [m["rs"], m["ld"], m["lq"], m["flux"], m["pp"], m["j"], m["b"], d["vmax"], d["imax"], d["kpd"],
              d["kid"], d["kpq"], d["kiq"], d["ld0"], d["lq0"], d["flux0"], d["decouple"], d["ts_cur"],
              d["h_sub"], d["n_cur"], d["n_sub"]]
    args = [repr(float(v)) for v in values] + [repr(W_REF), repr(KP), repr(TL)]
    out = subprocess.run([str(exe), str(cycles), str(repeats), *args], capture_output=True, text=True,
                         check=True, timeout=600)
    vals = [float(v) for v in out.stdout.split()]
    return vals[0], vals[1], vals[2:]


# ------------------------------------------------------------------------------------ simulate RTF
def simulate_rtf(repeat: int) -> dict[str, tuple[float, float, float, str]]:
    from hil.config import gain_set, load_plant_config, load_scenario
    from hil.app.report import default_quantisers
    from hil.control import controller_names
    from hil.app.sim import simulate

    cfg = load_plant_config()
    _, gains = gain_set("fair")
    sc = load_scenario("paper-load-step")
    q, label = default_quantisers()
    out = {}
    for name in controller_names():
        simulate(sc, name, gains, cfg, q)  # warm-up (caches, first allocations)
        walls = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            simulate(sc, name, gains, cfg, q)
            walls.append(time.perf_counter() - t0)
        rtf = [sc.duration_s / w for w in walls]
        # p90 of the wall time = the slow tail; its RTF is the 10th percentile of the RTFs
        out[name] = (statistics.median(walls), statistics.median(rtf), pct(rtf, 10), label)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=20000, help="plant cycles per timing (default 20000)")
    ap.add_argument("--repeat", type=int, default=15, help="repeats of each timing (default 15)")
    ap.add_argument("--no-c", action="store_true", help="skip the C comparison")
    args = ap.parse_args(argv)

    from hil.config import load_plant_config

    cfg = load_plant_config()
    n_sub = round(cfg.current_loop.rate_hz / cfg.simulation.cycle_hz) * round(
        cfg.simulation.substep_hz / cfg.current_loop.rate_hz)
    print(f"bench_plant: {args.cycles} cycles x {args.repeat} repeats, {n_sub} substeps/cycle; "
          f"load average {loadavg()} on {os.cpu_count()} CPUs", flush=True)
    rows: list[tuple[str, str, str]] = []

    with tempfile.TemporaryDirectory(prefix="bench-plant-") as tmp:
        cold = [first_call_s(str(Path(tmp) / f"cache{i}")) for i in range(3)]
        warm = [first_call_s(None) for _ in range(3)]
    rows.append(("numba compile (cold cache)", f"{statistics.median(cold):.2f} s",
                 "median of 3 fresh processes"))
    rows.append(("numba cache load (warm)", f"{1e3 * statistics.median(warm):.1f} ms", "median of 3"))

    p_loop_python(200)  # warm
    py = [p_loop_python(args.cycles)[0] for _ in range(args.repeat)]
    us_py = [1e6 * t / (args.cycles * n_sub) for t in py]
    rows.append(("Plant.step_cycle (Python wrapper + kernel)",
                 f"{statistics.median(us_py):.3f} µs/substep",
                 f"p90 {pct(us_py, 90):.3f}; {1e6 * statistics.median(py) / args.cycles:.1f} µs/cycle"))
    kern = [kernel_loop(args.cycles)[0] for _ in range(args.repeat)]
    us_k = [1e6 * t / (args.cycles * n_sub) for t in kern]
    rows.append(("numba kernel only (jitted loop)", f"{statistics.median(us_k):.3f} µs/substep",
                 f"p90 {pct(us_k, 90):.3f}; {1e6 * statistics.median(kern) / args.cycles:.2f} µs/cycle"))

    if not args.no_c:
        with tempfile.TemporaryDirectory(prefix="bench-plant-c-") as tmp:
            res = c_loop(args.cycles, args.repeat, Path(tmp))
        if isinstance(res, str):
            rows.append(("C (gcc -O2)", "not run", res))
        else:
            best, mean, state = res
            us_c = 1e6 * best / (args.cycles * n_sub)
            _, x_nb = kernel_loop(args.cycles)
            from hil.plant.system import X_E_IN, X_ID, X_IQ, X_W

            ref = [x_nb[X_W], x_nb[X_IQ], x_nb[X_ID], x_nb[X_E_IN]]
            pairs = zip(state[:2] + state[3:], ref[:2] + ref[3:])  # id (~0) left out of the relative check
            dev = max(abs(a - b) / max(abs(b), 1e-12) for a, b in pairs)
            rows.append(("C (gcc -O2), same cycle", f"{us_c:.3f} µs/substep",
                         f"best of {args.repeat} (mean {1e6 * mean / (args.cycles * n_sub):.3f}); "
                         f"numba kernel / C = {statistics.median(us_k) / us_c:.2f}x, "
                         f"Plant.step_cycle / C = {statistics.median(us_py) / us_c:.1f}x; "
                         f"final state vs numba: max rel. dev. {dev:.1e}"))
            if dev > 1e-6:
                print(f"WARNING: the C cycle and the numba plant disagree (rel. dev. {dev:.1e}): the plant "
                      "code changed and C_SOURCE in tools/bench_plant.py needs the same change", flush=True)

    rtf = simulate_rtf(args.repeat)
    for name, (wall, med, p90, label) in rtf.items():
        rows.append((f"simulate(paper-load-step), {name}", f"{med:.0f}x real time",
                     f"p90 (slow tail) {p90:.0f}x; median wall {1e3 * wall:.1f} ms for 2.0 s; quantisation "
                     f"{label.split(' ')[0]}"))

    w1 = max(len(r[0]) for r in rows)
    w2 = max(len(r[1]) for r in rows)
    print()
    print(f"{'measurement':<{w1}}  {'value':<{w2}}  notes")
    print(f"{'-' * w1}  {'-' * w2}  -----")
    for a, b, c in rows:
        print(f"{a:<{w1}}  {b:<{w2}}  {c}")
    worst = min(v[1] for v in rtf.values())
    print(f"\nreal-time target >= 50x: {'met' if worst >= 50 else 'NOT met'} (slowest controller median "
          f"{worst:.0f}x); load average now {loadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
