#!/usr/bin/env python3
"""Tune the `fair` gain set (and calibrate the `paper` set) in config/controllers.yaml.

Fair (DESIGN.md §1): every linearised loop — 1 ms sampling plus one cycle of command delay, the exact
10 kHz current loop, boundary layers taken as gains k3/phi, the SMDO linear (see hil/analysis/linear.py) — keeps
a sensitivity peak Ms <= 1.6, broken at the plant input *and* at the measured speed (they coincide for
PI and SMC; for SMC-SMDO, whose observer also feeds back the measured iq, the speed break is the
stricter one: hil.analysis.linear.worst_ms); within that, each controller's gains are
searched for the smallest speed drop on `paper-load-step` (from hil.app.sim.simulate, the same code and
frame quantisation as the daemons). Extras every candidate must meet:

- the rise time on `paper-speed-step` stays within 5 % of the torque-envelope limit (hard);
- the overshoot on `paper-speed-step` is <= 5 % (hard when some candidate meets it, else not applied);
- no limit cycle: peak-to-peak iq over the last 0.2 s of `paper-load-step` <= 2 A;
- settled before the load step: mean |speed error| over the 0.2 s before it <= 0.25 rpm, two steps of
  the speed frame (else the "drop" measures a transient that has not died out, and can even come out
  negative; it also rules out the slow creeping mode that a tiny surface integral leaves with the SMDO).

Search, per controller: the linear loop depends on two or three numbers, so the tool walks a grid of the
loop's *shape* and, for each shape, bisects the overall gain up to the Ms bound (Ms rises with gain); the
candidates are simulated and the best one is refined on a finer grid around it.

- PI: shape wz = ki/kp (the PI zero), gain kp.
- SMC (sat, smc-smdo): inside the boundary layer u = (c*e + k1*s)/a0 + (k3/phi)*s = c/a0*e + h*s with
  h = k1/a0 + k3/phi, so the linear loop depends on c (shape) and h (gain) only; with the SMDO, wo is a
  second shape parameter. The split of h between k1 and k3/phi and the layer widths phi, phi0 only act
  outside the layers: chosen afterwards as the *smallest* layers whose drop is within 1 % of the best,
  then the smallest switching gain k3 among those.

Ranking: the smallest drop wins, but drops within 1 % of the best count as a tie, broken by the faster
recovery (within the Ms bound the drop is set by the proportional action and hardly moves with the
integral action, while the recovery time does).
- smc-sign: sign() has no small-signal gain, so its linear part (c, k1, with k3 dropped) is tuned for
  Ms <= 1.6 exactly like smc-sat with k3 = 0, and k3 is then set small: 1.25x the current that the
  friction needs at the rated speed (so the switching term can hold the surface at no load; under the
  40 N*m load the integral surface takes the rest — the trap DESIGN.md §1 names).

The `paper` set (``--paper``): the PI is calibrated to the paper's PI figures (185 rpm drop, 0.31 s
recovery on `paper-load-step`) by Nelder-Mead on (log kp, log ki); the SMC variants keep strong
paper-style gains (not Ms-bounded). Ms of every loop in both sets is printed.

Usage: tools/tune_fair.py [--write] [--paper] [--budget S] [--only pi,smc-sat,...]
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.config import DEFAULT_GAINS_CONFIG, GainSet, gain_set, load_plant_config, load_scenario  # noqa: E402
from hil.control import controller_names, has_observer, nominal_model  # noqa: E402
from hil.analysis.linear import worst_ms  # noqa: E402
from hil.analysis.metrics import compute_metrics  # noqa: E402
from hil.analysis.envelope import envelope_rise_time_s  # noqa: E402
from hil.app.report.runs import default_quantisers  # noqa: E402
from hil.app.sim import simulate  # noqa: E402

MS_MAX = 1.6
OVERSHOOT_MAX_PCT = 5.0
RISE_TOL = 0.05
RIPPLE_MAX_A = 2.0
DROP_TIE = 0.01  # drops within 1 % of the best are a tie
SETTLED_RPM = 0.25  # settled before the load step: mean |error| over 0.2 s <= 2 LSB of the speed frame
PAPER_PI_DROP_RPM = 185.0
PAPER_PI_RECOVERY_S = 0.31


def with_gains(base: GainSet, **groups: dict) -> GainSet:
    """A copy of ``base`` with the given controllers' groups (``pi``, ``smc-sat``...) replaced."""
    return base.replaced(**groups)


@dataclass
class Result:
    name: str
    gains: GainSet
    ms: float
    drop: float | None = None
    recovery: float | None = None
    ripple: float | None = None
    rise: float | None = None
    overshoot: float | None = None
    pre_error: float | None = None  # mean |error| over the 0.2 s before the load step [rpm]
    note: str = ""
    extra: dict = field(default_factory=dict)

    def ok(self, rise_limit: float, need_overshoot: bool) -> bool:
        if self.drop is None or not math.isfinite(self.ms) or self.ms > MS_MAX + 1e-9:
            return False
        if self.rise is None or self.rise > rise_limit * (1 + RISE_TOL):
            return False
        if self.ripple is None or self.ripple > RIPPLE_MAX_A:
            return False
        if self.pre_error is None or self.pre_error > SETTLED_RPM:
            return False
        if need_overshoot and (self.overshoot is None or self.overshoot > OVERSHOOT_MAX_PCT):
            return False
        return True


class Tuner:
    def __init__(self, budget_s: float, verbose: bool = True) -> None:
        self.cfg = load_plant_config()
        self.model = nominal_model(self.cfg)
        self.a0 = self.model.a0
        _, self.base = gain_set("fair")
        self.q, self.q_label = default_quantisers()
        self.load_step = load_scenario("paper-load-step")
        self.speed_step = load_scenario("paper-speed-step")
        self.rise_limit = envelope_rise_time_s(self.cfg, self.speed_step.speed_ref[-1].rpm)
        self.t0 = time.perf_counter()
        self.budget = budget_s
        self.verbose = verbose
        self.n_sims = 0

    # ------------------------------------------------------------------ helpers
    def log(self, msg: str) -> None:
        if self.verbose:
            print(f"[{time.perf_counter() - self.t0:6.1f} s] {msg}", flush=True)

    def out_of_time(self) -> bool:
        return time.perf_counter() - self.t0 > self.budget

    def ms(self, name: str, gains: GainSet) -> float:
        return worst_ms(name, gains, self.cfg, n=1500)

    def evaluate(self, name: str, gains: GainSet, note: str = "") -> Result:
        r = Result(name, gains, self.ms(name, gains), note=note)
        if not math.isfinite(r.ms):
            return r
        obs = has_observer(name)
        m1 = compute_metrics(simulate(self.load_step, name, gains, self.cfg, self.q), self.load_step, obs)
        m2 = compute_metrics(simulate(self.speed_step, name, gains, self.cfg, self.q), self.speed_step, obs)
        self.n_sims += 2
        r.drop, r.recovery, r.ripple = m1["speed_drop_rpm"], m1["recovery_time_s"], m1["iq_ripple_a"]
        r.pre_error = m1["steady_state_error_rpm"]
        r.rise, r.overshoot = m2["rise_time_s"], m2["overshoot_pct"]
        r.extra["no_load_ripple"] = m2["iq_ripple_a"]
        return r

    def max_gain(self, make, name: str, lo: float, hi: float, iters: int = 40) -> float | None:
        """Largest x in [lo, hi] with Ms(make(x)) <= MS_MAX: a log grid finds the top of the feasible
        range (Ms is not monotone at very low gain: a too-soft loop is poorly damped too), then bisection."""
        xs = np.geomspace(lo, hi, 31)
        feas = [self.ms(name, make(float(x))) <= MS_MAX for x in xs]
        if not any(feas):
            return None
        top = max(i for i, f in enumerate(feas) if f)
        if top == len(xs) - 1:
            return float(hi)
        a, b = math.log(xs[top]), math.log(xs[top + 1])
        for _ in range(iters):
            mid = 0.5 * (a + b)
            if self.ms(name, make(math.exp(mid))) <= MS_MAX:
                a = mid
            else:
                b = mid
        return math.exp(a) * 0.999  # margin so that 4-digit rounding cannot cross the bound

    def pick(self, results: list[Result]) -> Result:
        """Best drop among the feasible (overshoot <= 5 % only when someone achieves it); candidates
        within 1 % of the best drop count as equal and the fastest recovery among them wins (the drop
        hardly depends on the integral action, the recovery strongly does)."""
        need_os = any(r.ok(self.rise_limit, True) for r in results)
        ok = [r for r in results if r.ok(self.rise_limit, need_os)]
        if not ok:
            raise RuntimeError(f"no feasible candidate among {len(results)}")
        best = min(r.drop for r in ok)
        near = [r for r in ok if r.drop <= best + DROP_TIE * abs(best)]
        return min(near, key=lambda r: (math.inf if r.recovery is None else r.recovery, r.drop))

    def line(self, r: Result) -> str:
        return (f"Ms {r.ms:5.3f}  drop {fmt(r.drop, '7.2f')} rpm  rec {fmt(r.recovery, '6.3f')} s  "
                f"rise {fmt(r.rise, '5.3f')} s  os {fmt(r.overshoot, '5.2f')} %  "
                f"ripple {fmt(r.ripple, '5.2f')} A"
                f"  {r.note}")

    def scan(self, name: str, shapes: list, make_family, lo: float, hi: float) -> list[Result]:
        out = []
        for shape in shapes:
            if self.out_of_time():
                self.log(f"{name}: time budget reached, stopping the scan")
                break
            make = make_family(shape)
            x = self.max_gain(make, name, lo, hi)
            if x is None:
                continue
            r = self.evaluate(name, make(x), note=f"shape={fmt_shape(shape)} gain={x:.4g}")
            r.extra.update(shape=shape, gain=x)
            self.log(f"{name:8s} {self.line(r)}")
            out.append(r)
        return out

    # ------------------------------------------------------------------ PI
    def tune_pi(self) -> Result:
        def family(wz):
            return lambda kp: with_gains(self.base, pi={"kp": kp, "ki": kp * wz})

        res = self.scan("pi", list(np.geomspace(5, 300, 10)), family, 0.05, 1000)
        return self.refine("pi", res, family, 0.05, 1000)

    def refine(self, name: str, res: list[Result], family, lo: float, hi: float, rounds: int = 4) -> Result:
        """Finer grids around the best shape, re-centred until the centre stays the best (pattern search)."""
        done: set = set()
        for _ in range(rounds):
            best = self.pick(res)
            shape = best.extra["shape"]
            if shape in done or self.out_of_time():
                break
            done.add(shape)
            if isinstance(shape, tuple):
                c, wo = shape
                cs = list(np.geomspace(c / 1.5, c * 1.5, 5)) if c > 0 else [0.0, 0.25, 0.5]
                if 0 < c <= 1.0:
                    cs = [0.0, *cs]  # a tiny surface integral: try none at all
                grid = [(float(cc), float(ww)) for cc in cs
                        for ww in np.geomspace(wo / 1.4, wo * 1.4, 5) if (cc, ww) != shape]
            else:
                grid = [x for x in np.geomspace(shape / 1.5, shape * 1.5, 7) if x != shape]
            res = res + self.scan(name, grid, family, lo, hi)
            now = fmt_shape(self.pick(res).extra["shape"])
            self.log(f"{name}: refined around {fmt_shape(shape)} -> {now}")
        return self.pick(res)

    # ------------------------------------------------------------------ SMC
    def _smc_group(self, c: float, h: float, frac_sw: float, phi: float) -> dict:
        g = h * frac_sw
        return {"c": c, "k1": self.a0 * (h - g), "k3": g * phi, "phi": phi}

    def tune_smc(self, name: str) -> Result:
        frac0 = 0.0 if name == "smc-sign" else 0.5
        phi_lin = 1000.0  # a layer wider than any error: the linear loop
        obs_lin = {"phi0": 1000.0}

        def family(shape):
            c, wo = shape if isinstance(shape, tuple) else (shape, None)

            def make(h):
                grp = self._smc_group(c, h, frac0, phi_lin)
                if name == "smc-sign":
                    grp["k3"] = 0.0
                if wo is not None:
                    grp.update(obs_lin, omega_o=wo)
                return with_gains(self.base, **{name: grp})
            return make

        if name == "smc-smdo":
            # c = 0 included: the observer alone can provide the integral action
            shapes = [(float(c), float(wo)) for c in [0.0, *np.geomspace(0.5, 200, 8)]
                      for wo in np.geomspace(50, 800, 6)]
        else:
            shapes = list(np.geomspace(2, 300, 10))
        res = self.scan(name, shapes, family, 1e-3, 1e3)
        res = [self.refine(name, res, family, 1e-3, 1e3)] + res
        lin = self.pick(res)
        self.log(f"{name}: best linear shape {fmt_shape(lin.extra['shape'])}, h = {lin.extra['gain']:.4g}")
        return self.layers(name, lin)

    def layers(self, name: str, lin: Result) -> Result:
        """Choose the switching split and the smallest boundary layers that keep the linear drop."""
        shape, h = lin.extra["shape"], lin.extra["gain"]
        c, wo = shape if isinstance(shape, tuple) else (shape, None)
        cands = []
        if name == "smc-sign":
            kt = self.cfg.motor.torque_constant
            w_rated = self.cfg.motor.rated_speed_rpm * math.pi / 30
            k3 = round(1.25 * self.cfg.mechanics.friction_nms_per_rad * w_rated / kt * 2) / 2
            grp = self._smc_group(c, h, 0.0, 1.0)
            grp["k3"] = k3
            r = self.evaluate(name, with_gains(lin.gains, **{"smc-sign": grp}),
                              note=f"k3={k3} (1.25x friction current at rated speed)")
            self.log(f"{name:8s} {self.line(r)}")
            # Ms of the linear part (k3 dropped) is what the fair bound applies to
            r.ms = lin.ms
            r.extra.update(lin.extra)
            return r
        phis = [0.5, 1, 2, 5, 10, 20]
        phi0s = [0.5, 1, 2, 5, 10] if wo is not None else [None]
        for frac in (0.2, 0.5, 0.8):
            for phi in phis:
                for phi0 in phi0s:
                    if self.out_of_time():
                        break
                    groups = {name: self._smc_group(c, h, frac, phi)}
                    if groups[name]["k3"] > self.model.i_max_a:
                        continue  # a switching gain beyond the current limit only saturates
                    if wo is not None:
                        groups[name].update(omega_o=wo, phi0=phi0)
                    note = f"k3/phi share {frac} phi={phi}" + (f" phi0={phi0}" if phi0 else "")
                    r = self.evaluate(name, with_gains(lin.gains, **groups), note=note)
                    r.extra.update(lin.extra, frac=frac, phi=phi, phi0=phi0)
                    cands.append(r)
        feas = [r for r in cands if r.ok(self.rise_limit, (lin.overshoot or 0) <= OVERSHOOT_MAX_PCT)]
        if not feas:
            return lin
        best = min(r.drop for r in feas)
        near = [r for r in feas if r.drop <= best + DROP_TIE * abs(best)]
        # smallest layers first (most sliding-mode-like), then the smallest switching gain k3
        chosen = min(near, key=lambda r: (r.extra["phi"] * (r.extra["phi0"] or 1.0), r.extra["frac"]))
        self.log(f"{name:8s} layers: {self.line(chosen)}")
        return chosen

    # ------------------------------------------------------------------ paper PI
    def calibrate_paper_pi(self, paper: GainSet) -> Result:
        """The PI gains (3 significant digits) closest to the paper's PI figures on paper-load-step.

        Cost: squared relative errors of drop and recovery. The recovery time is a step function of the
        gains (it jumps when an oscillation peak leaves the ±10 rpm band), so this is a grid search
        (coarse, then twice finer around the best), not a gradient method.
        """
        cache: dict = {}

        def run(kp: float, ki: float) -> dict:
            key = (kp, ki)
            if key not in cache:
                g = with_gains(paper, pi={"kp": kp, "ki": ki})
                cache[key] = compute_metrics(simulate(self.load_step, "pi", g, self.cfg, self.q),
                                             self.load_step, False)
                self.n_sims += 1
            return cache[key]

        def cost(kp: float, ki: float) -> float:
            m = run(kp, ki)
            drop, rec = m["speed_drop_rpm"], m["recovery_time_s"]
            if drop is None or rec is None:
                return math.inf
            return (((drop - PAPER_PI_DROP_RPM) / PAPER_PI_DROP_RPM) ** 2
                    + ((rec - PAPER_PI_RECOVERY_S) / PAPER_PI_RECOVERY_S) ** 2)

        kp_c, ki_c, span_kp, span_ki = 1.6, 15.0, 2.0, 5.0
        best = (kp_c, ki_c)
        for level in range(3):
            grid = [(rounded(kp, 3), rounded(ki, 3))
                    for kp in np.geomspace(best[0] / span_kp, best[0] * span_kp, 9)
                    for ki in np.geomspace(best[1] / span_ki, best[1] * span_ki, 9)]
            best = min(grid + [best], key=lambda x: cost(*x))
            m = run(*best)
            self.log(f"paper PI level {level}: kp={best[0]} ki={best[1]} drop {m['speed_drop_rpm']:.1f} rpm "
                     f"recovery {m['recovery_time_s']} s (cost {cost(*best):.4f})")
            span_kp, span_ki = span_kp ** 0.4, span_ki ** 0.4
        g = with_gains(paper, pi={"kp": best[0], "ki": best[1]})
        r = self.evaluate("pi", g, note="paper-calibrated")
        self.log(f"paper PI: kp={best[0]} ki={best[1]}  {self.line(r)}")
        return r


def fmt(x, spec: str) -> str:
    return "—".rjust(len(format(0.0, spec))) if x is None else format(x, spec)


def fmt_shape(shape) -> str:
    if isinstance(shape, tuple):
        return "(" + ", ".join(f"{s:.4g}" for s in shape) + ")"
    return f"{shape:.4g}"


def rounded(x: float, sig: int = 4) -> float:
    return float(f"{x:.{sig}g}")


def gains_lines(g: GainSet) -> dict[str, str]:
    """The flow-mapping text of each controller's group of a gain set, values rounded to 4 digits."""
    def grp(d: dict) -> str:
        return "{" + ", ".join(f"{k}: {rounded(v)}" for k, v in d.items()) + "}"
    return {name: grp(gains.model_dump()) for name, gains in g.groups.items()}


def write_set(path: Path, set_name: str, g: GainSet) -> None:
    """Replace the values of one set in controllers.yaml, keeping its layout, keys and comments."""
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines(keepends=True)
    start = next(i for i, ln in enumerate(lines) if re.match(rf"^  {re.escape(set_name)}:\s*$", ln))
    end = next((i for i in range(start + 1, len(lines)) if re.match(r"^  \S", lines[i])), len(lines))
    new = gains_lines(g)
    for i in range(start + 1, end):
        m = re.match(r"^(    )([a-z0-9-]+): \{.*\}(\s*)$", lines[i])
        if m and m.group(2) in new:
            lines[i] = f"{m.group(1)}{m.group(2)}: {new[m.group(2)]}{m.group(3)}"
    path.write_text("".join(lines), encoding="utf-8")


def rounded_set(g: GainSet) -> GainSet:
    return g.replaced(**{name: {k: rounded(v) for k, v in gains.model_dump().items()}
                         for name, gains in g.groups.items()})


#: the controllers this tool has a tuning strategy for (a registered controller without one is skipped
#: by the search but still evaluated in both sets when the gain file has it)
TUNED = ("pi", "smc-sign", "smc-sat", "smc-smdo")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", action="store_true", help="write the result into config/controllers.yaml")
    ap.add_argument("--paper", action="store_true", help="also calibrate the paper set's PI")
    ap.add_argument("--budget", type=float, default=900.0, help="time budget in seconds (default 900)")
    ap.add_argument("--only", default=",".join(TUNED), help="controllers to tune (comma separated; "
                    f"default and known to this tool: {', '.join(TUNED)})")
    args = ap.parse_args(argv)
    unknown = [n for n in args.only.split(",") if n not in TUNED]
    if unknown:
        ap.error(f"--only: no tuning strategy here for {', '.join(unknown)} (known: {', '.join(TUNED)})")

    tuner = Tuner(args.budget)
    tuner.log(f"quantisation: {tuner.q_label}; torque-envelope rise-time limit {tuner.rise_limit:.4f} s; "
              f"Ms <= {MS_MAX}")
    chosen: dict[str, Result] = {}
    for name in args.only.split(","):
        tuner.log(f"== {name}")
        chosen[name] = tuner.tune_pi() if name == "pi" else tuner.tune_smc(name)

    # assemble the fair set: each controller's own group from its winner
    fair = tuner.base
    for name, r in chosen.items():
        fair = with_gains(fair, **{name: r.gains.of(name)})
    fair = rounded_set(fair)
    evaluated = [n for n in controller_names() if n in fair.groups]
    final = {name: tuner.evaluate(name, fair) for name in evaluated}
    if "smc-sign" in final:
        final["smc-sign"].note = "Ms of the linear part (k3 dropped)"

    _, paper = gain_set("paper")
    paper_res: dict[str, Result] = {}
    if args.paper:
        paper_res["pi"] = tuner.calibrate_paper_pi(paper)
        paper = rounded_set(paper_res["pi"].gains)
    for name in evaluated:
        paper_res[name] = tuner.evaluate(name, paper)

    print()
    print(f"quantisation: {tuner.q_label}; envelope rise-time limit {tuner.rise_limit:.4f} s; "
          f"{tuner.n_sims} simulations in {time.perf_counter() - tuner.t0:.1f} s")
    for set_name, res, g in (("fair", final, fair), ("paper", paper_res, paper)):
        print(f"\n{set_name} set")
        print(f"{'controller':10s} {'gains':58s} {'Ms':>6s} {'drop rpm':>9s} {'rec s':>7s} {'rise s':>7s} "
              f"{'os %':>6s} {'ripple A':>8s}")
        lines = gains_lines(g)
        for name in evaluated:
            r = res[name]
            gl = lines[name]
            print(f"{name:10s} {gl:58s} {r.ms:6.3f} {fmt(r.drop, '9.2f')} {fmt(r.recovery, '7.3f')} "
                  f"{fmt(r.rise, '7.3f')} {fmt(r.overshoot, '6.2f')} {fmt(r.ripple, '8.2f')}")
    if args.write:
        path = DEFAULT_GAINS_CONFIG
        write_set(path, "fair", fair)
        if args.paper:
            write_set(path, "paper", paper)
        print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
