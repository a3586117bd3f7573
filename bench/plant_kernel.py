"""Plant kernel speed: simulated seconds per wall second of plant.kernel.advance at its 0.1 ms step.

    python bench/plant_kernel.py [--reps R] [--quick] [--against REV_OR_FILE]

1. Case 1 replay: the inputs the plant really got in ``hil.rig.runner.run_lockstep(case1)`` (recorded
   by wrapping ``Powertrain.advance`` in this process; plant/ is not edited), replayed into
   ``kernel.advance`` one 10 ms tick (100 steps) per call as the rig calls it; the replay must end
   in the lockstep's final state bit for bit.  The same replay with the loop over the ticks
   compiled as well (the kernel alone, without the ~0.5 us of entering numba from Python each
   tick), and constant Case-1-like inputs (APP 0.8, 1st gear, C1 locked) in one call of 40 s.
2. The same equations under scipy: the bench writes the right-hand side of the kernel's ODE for
   two stretches where it is smooth -- 10 s in 1st gear with C1 locked (4 DoF: engine + C1,
   C2 output side, differential, wheel; plus the three spring angles and the engine torque lag)
   and a 1 s launch with C1 slipping at constant force (5 DoF) -- and integrates them with
   solve_ivp LSODA and RK45 (and odeint, LSODA without solve_ivp's Python stepping loop).  The
   error of every method is the largest speed error at the 10 ms sample points against a fine
   reference (DOP853, rtol 1e-13, cross-checked with Radau; DOP853 at 1e-12 was 2e-6 rad/s off
   in the locked stretch, where Radau 1e-11 and DOP853 1e-13 agree to 9e-8, and 2e-6 is a fifth
   of the kernel's error there); each scipy method gets the loosest rtol (scanned in steps of
   sqrt(10), then bisected in log rtol to within a factor 1.075) whose error is no larger than
   the kernel's, and is then timed against the kernel, interleaved (the kernel's 10 ms sampling
   loop compiled, as scipy samples t_eval inside its own loop).  The right-hand side is
   numba-compiled so scipy pays as little as possible per evaluation.  Running the kernel at half
   its step must quarter its error (second order, plant/kernel.py): that checks the ODE written
   here is the kernel's.  One more row restarts LSODA every 10 ms, which is what the rig would
   need (the TCM's commands change every tick).
   ``--against`` times another kernel (a git revision's plant/kernel.py with the
   plant/kernel_*.py it imports, or a single-file kernel) on the same replay, interleaved with
   this one: a kernel change's gain as a ratio from one run (this machine's speed drifts by up to
   2x within minutes, so two runs are not comparable), with whether the two end in the same state
   and give the same per-call aggregates.
3. The kernel with numba off: ``kernel.advance.py_func`` (the Python loop, inner helpers still
   compiled) and a subprocess with NUMBA_DISABLE_JIT=1 (all Python), on 0.2 s of the replay,
   scaled to simulated seconds per wall second.
"""
from __future__ import annotations

import argparse
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from numba import njit
from scipy.integrate import odeint, solve_ivp

from plant import kernel as K
from plant.physics import Powertrain

TICK_STEPS = 100       # steps per 10 ms frame at the 0.1 ms step
GOAL_RTF = 2000.0
GOAL_VS_LSODA = 5.0
REFINE_STEPS = 4       # bisections of the rtol bracket: to within a factor 10**(0.5 / 16) = 1.075


def load() -> str:
    a = os.getloadavg()
    return f"{a[0]:.2f} {a[1]:.2f} {a[2]:.2f}"


def timed(fn, reps: int) -> list[float]:
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def interleaved(fns: dict, reps: int) -> dict[str, list[float]]:
    times = {k: [] for k in fns}
    keys = list(fns)
    for r in range(reps):
        for k in (keys if r % 2 == 0 else keys[::-1]):
            t0 = time.perf_counter()
            fns[k]()
            times[k].append(time.perf_counter() - t0)
    return times


# ---------------------------------------------------------------------------------------------
# 1. Case 1 replay
# ---------------------------------------------------------------------------------------------


def record_case1():
    """Run the Case 1 lockstep once and record what every Powertrain.advance got."""
    from hil.rig.runner import run_lockstep
    from hil.rig.scenario import load_scenario

    log: list[tuple[np.ndarray, int]] = []
    first: dict[str, np.ndarray] = {}
    orig = Powertrain.advance

    def recording_advance(self, duration_s):
        if not first:
            first.update(x=self.x.copy(), p=self.p.copy(), w=self.map_w.copy(),
                         t=self.map_t.copy())
        log.append((self.u.copy(), int(round(duration_s / self.dt_s))))
        return orig(self, duration_s)

    Powertrain.advance = recording_advance
    try:
        result = run_lockstep(load_scenario("case1"))
    finally:
        Powertrain.advance = orig
    return first, log, result.plant.powertrain.x.copy(), result


def replay(first, log, upto=None, x=None):
    x = first["x"].copy() if x is None else x
    out = K.new_out()
    p, w, t = first["p"], first["w"], first["t"]
    adv = K.advance
    for u, n in log[:upto]:
        adv(x, p, u, n, out, w, t)
    return x


def _make_replay_compiled(advance):
    @njit(cache=False)
    def replay_ticks(x, p, inputs, steps, out, w, t, outs):
        """The same replay with the loop over ticks compiled too: the kernel alone, without the
        per-call cost of entering numba from Python (~0.2-0.5 us a tick); every call's
        aggregates are kept in outs (to compare two kernels by)."""
        for i in range(inputs.shape[0]):
            advance(x, p, inputs[i], steps[i], out, w, t)
            outs[i, :] = out
        return x
    return replay_ticks


_replay_compiled = _make_replay_compiled(K.advance)


def replay_compiled(first, log, kernel=K, fn=None, outs=None):
    inputs = np.array([u for u, _ in log])
    steps = np.array([n for _, n in log], dtype=np.int64)
    outs = np.zeros((len(log), kernel.N_OUT)) if outs is None else outs
    return (fn or _replay_compiled)(first["x"].copy(), first["p"], inputs, steps, kernel.new_out(),
                                    first["w"], first["t"], outs)


def load_kernel(rev_or_file: str):
    """plant/kernel.py of a git revision with the plant/kernel_*.py modules it imports (or a
    single-file kernel), imported as a package of its own: ``kernel_against.kernel``."""
    import importlib
    path = Path(rev_or_file)
    pkg = Path(tempfile.mkdtemp(prefix="kernel_against_")) / "kernel_against"
    pkg.mkdir()
    if path.is_file():
        (pkg / "kernel.py").write_text(path.read_text(encoding="utf-8"), encoding="utf-8")
    else:
        root = Path(__file__).resolve().parent.parent
        try:
            names = subprocess.run(["git", "ls-tree", "--name-only", f"{rev_or_file}:plant"], cwd=root,
                                   check=True, capture_output=True, text=True).stdout.split()
            for name in names:
                if name == "kernel.py" or (name.startswith("kernel_") and name.endswith(".py")):
                    text = subprocess.run(["git", "show", f"{rev_or_file}:plant/{name}"], cwd=root,
                                          check=True, capture_output=True, text=True).stdout
                    (pkg / name).write_text(text, encoding="utf-8")
        except (OSError, subprocess.CalledProcessError) as e:
            why = str(getattr(e, "stderr", None) or e).strip()
            raise SystemExit(f"--against {rev_or_file}: neither a file nor a git revision with "
                             f"plant/kernel.py ({why})") from None
        if not (pkg / "kernel.py").is_file():
            raise SystemExit(f"--against {rev_or_file}: that revision has no plant/kernel.py")
    (pkg / "__init__.py").write_text("", encoding="utf-8")
    sys.path.insert(0, str(pkg.parent))
    return importlib.import_module("kernel_against.kernel")


# ---------------------------------------------------------------------------------------------
# 2. the kernel's ODE on two smooth stretches, written out again for scipy
# ---------------------------------------------------------------------------------------------


@njit(cache=False)
def _engine_target(w, p, mw, mt, app):
    t = app * K.interp(w, mw, mt)
    if w > p[K.P_W_LIMIT]:
        cut = 1.0 - (w - p[K.P_W_LIMIT]) / p[K.P_W_LIMIT_BAND]
        t *= cut if cut > 0.0 else 0.0
    return t


@njit(cache=False)
def _driveline(w_d, w_w, w_co1, w_co2, phi1, phi2, phi3, p, r1, r2):
    """Spring torques, differential and wheel accelerations (eq. 3.36-3.54, flat road, no brake)."""
    w_p1 = r1 * w_d
    w_p2 = r2 * w_d
    tk1 = p[K.P_K1] * phi1 + p[K.P_C1] * (w_co1 - w_p1)
    tk2 = p[K.P_K1] * phi2 + p[K.P_C1] * (w_co2 - w_p2)
    tk3 = p[K.P_K3] * phi3 + p[K.P_C3] * (w_d - w_w)
    jd = p[K.P_JFIX] + p[K.P_JP1] * r1 * r1 + p[K.P_JP2] * r2 * r2
    td = (-tk3 - p[K.P_CD] * w_d + r1 * (tk1 - p[K.P_CG] * w_p1)
          + r2 * (tk2 - p[K.P_CG] * w_p2))
    v = w_w * p[K.P_R]
    fade = min(max(v / p[K.P_V_FADE], -1.0), 1.0)
    f_roll = p[K.P_F] * p[K.P_M] * p[K.P_G] * fade
    f_aero = 0.5 * p[K.P_CDA] * v * abs(v)
    a_w = (tk3 - (f_roll + f_aero) * p[K.P_R]) / p[K.P_MEFF]
    return tk1, tk2, td / jd, a_w, w_p1, w_p2


@njit(cache=False)
def rhs_locked(t, y, p, mw, mt, app, r1, r2):
    """C1 locked, C2 open: y = [w_e(=w_co1), w_co2, w_d, w_w, phi1, phi2, phi3, T_e]."""
    w_e, w_co2, w_d, w_w, te = y[0], y[1], y[2], y[3], y[7]
    tk1, tk2, a_d, a_w, w_p1, w_p2 = _driveline(w_d, w_w, w_e, w_co2, y[4], y[5], y[6], p, r1, r2)
    jco = p[K.P_JCO]
    drive = te - p[K.P_CE] * w_e
    dy = np.empty(8)
    dy[0] = (drive - tk1) / (p[K.P_JE] + jco)      # eq. 3.9-3.11 with C2 carrying nothing
    dy[1] = -tk2 / jco
    dy[2] = a_d
    dy[3] = a_w
    dy[4] = w_e - w_p1
    dy[5] = w_co2 - w_p2
    dy[6] = w_d - w_w
    dy[7] = (_engine_target(w_e, p, mw, mt, app) - te) / p[K.P_TAU_E]
    return dy


@njit(cache=False)
def rhs_slip(t, y, p, mw, mt, app, r1, r2, f1):
    """C1 slipping at force f1, C2 open: y = [w_e, w_co1, w_co2, w_d, w_w, phi1, phi2, phi3, T_e]."""
    w_e, w_co1, w_co2, w_d, w_w, te = y[0], y[1], y[2], y[3], y[4], y[8]
    tk1, tk2, a_d, a_w, w_p1, w_p2 = _driveline(w_d, w_w, w_co1, w_co2, y[5], y[6], y[7], p, r1, r2)
    s1 = w_e - w_co1
    tc1 = f1 * K.mu_dyn(p, s1) * p[K.P_RM] * p[K.P_Z] * (1.0 if s1 > 0 else -1.0)
    jco = p[K.P_JCO]
    dy = np.empty(9)
    dy[0] = (te - p[K.P_CE] * w_e - tc1) / p[K.P_JE]
    dy[1] = (tc1 - tk1) / jco
    dy[2] = -tk2 / jco
    dy[3] = a_d
    dy[4] = a_w
    dy[5] = w_co1 - w_p1
    dy[6] = w_co2 - w_p2
    dy[7] = w_d - w_w
    dy[8] = (_engine_target(w_e, p, mw, mt, app) - te) / p[K.P_TAU_E]
    return dy


@njit(cache=False)
def _sample(x, p, u, steps, n_samples, out, mw, mt, idx):
    """``n_samples`` calls of the kernel, x[idx] after each."""
    res = np.empty((n_samples, idx.shape[0]))
    for k in range(n_samples):
        K.advance(x, p, u, steps, out, mw, mt)
        for j in range(idx.shape[0]):
            res[k, j] = x[idx[j]]
    return res


class Stretch:
    """One smooth stretch: kernel set-up, ODE, sampling grid."""

    def __init__(self, name, duration_s, locked: bool, app: float, v0_m_s: float,
                 w_e0_rpm: float | None, f1: float):
        self.name, self.duration_s, self.locked, self.app, self.f1 = name, duration_s, locked, app, f1
        pt = Powertrain(gear_p1=1, gear_p2=2, v0_m_s=v0_m_s)
        self.p, self.mw, self.mt = pt.p, pt.map_w, pt.map_t
        self.r1, self.r2 = pt.p[K.P_RATIO + 1], pt.p[K.P_RATIO + 2]
        x, u = pt.x, pt.u
        w_d = x[K.X_WD]
        w_e = self.r1 * w_d if locked else w_e0_rpm / 60.0 * 2.0 * np.pi
        x[K.X_WE] = w_e
        x[K.X_WCO1] = self.r1 * w_d if not locked else w_e
        x[K.X_IDLE_I] = 0.0
        x[K.X_TE] = app * K.interp(w_e, pt.map_w, pt.map_t)      # torque lag settled
        x[K.X_F1] = f1
        x[K.X_LOCK1] = 1.0 if locked else 0.0
        u[K.U_APP] = app
        u[K.U_F1_SET] = f1
        u[K.U_F2_SET] = 0.0
        self.x0, self.u = x.copy(), u.copy()
        self.n_samples = int(round(duration_s / (TICK_STEPS * pt.dt_s)))
        self.t_eval = np.arange(1, self.n_samples + 1) * TICK_STEPS * pt.dt_s
        if locked:
            self.y0 = x[[K.X_WE, K.X_WCO2, K.X_WD, K.X_WW, K.X_PHI1, K.X_PHI2, K.X_PHI3, K.X_TE]]
            self.speeds = [0, 1, 2, 3]
            self.kernel_idx = [K.X_WE, K.X_WCO2, K.X_WD, K.X_WW]
            self.args = (self.p, self.mw, self.mt, app, self.r1, self.r2)
            self.rhs = rhs_locked
        else:
            self.y0 = x[[K.X_WE, K.X_WCO1, K.X_WCO2, K.X_WD, K.X_WW, K.X_PHI1, K.X_PHI2,
                         K.X_PHI3, K.X_TE]]
            self.speeds = [0, 1, 2, 3, 4]
            self.kernel_idx = [K.X_WE, K.X_WCO1, K.X_WCO2, K.X_WD, K.X_WW]
            self.args = (self.p, self.mw, self.mt, app, self.r1, self.r2, f1)
            self.rhs = rhs_slip
        self.y0 = np.array(self.y0, dtype=float)

    def kernel(self, refine: int = 1, check: bool = True) -> np.ndarray:
        """Kernel sampled every 10 ms: speeds (n_samples, n_speeds), the sampling loop compiled
        (as scipy samples t_eval inside its own loop; no Python per sample in the timing), then
        a check that the stretch stayed smooth.  ``refine``: run at step / refine (a consistency
        check of the ODE above)."""
        p, steps = self.p, TICK_STEPS
        if refine != 1:
            p = p.copy()
            p[K.P_DT] /= refine
            steps *= refine
        idx = np.array(self.kernel_idx + [K.X_LOCK1, K.X_IDLE_ACTIVE], dtype=np.int64)
        res = _sample(self.x0.copy(), p, self.u, steps, self.n_samples, K.new_out(), self.mw, self.mt, idx)
        if check:
            n = len(self.kernel_idx)
            bad = ((res[:, n] > 0) != self.locked) | (res[:, n + 1] > 0) | (res[:, 0] > p[K.P_W_LIMIT])
            if bad.any():
                raise AssertionError(f"{self.name}: the stretch left its smooth regime at sample "
                                     f"{int(np.argmax(bad))}")
        return res[:, :len(self.kernel_idx)]

    def fun(self):
        rhs, args = self.rhs, self.args
        return lambda t, y: rhs(t, y, *args)

    def ivp(self, method, rtol, atol=None):
        sol = solve_ivp(self.fun(), (0.0, self.duration_s), self.y0, method=method, rtol=rtol,
                        atol=rtol * 1e-3 if atol is None else atol, t_eval=self.t_eval)
        if not sol.success:
            raise RuntimeError(f"{method} rtol={rtol}: {sol.message}")
        return sol.y[self.speeds].T, sol.nfev

    def ivp_per_tick(self, method, rtol):
        """Restarted every 10 ms, as the rig would need it (the TCM's inputs change every tick)."""
        fun, y, ys, nfev, t0 = self.fun(), self.y0, [], 0, 0.0
        for t1 in self.t_eval:
            sol = solve_ivp(fun, (t0, t1), y, method=method, rtol=rtol, atol=rtol * 1e-3)
            y, t0 = sol.y[:, -1], t1
            ys.append(y[self.speeds])
            nfev += sol.nfev
        return np.array(ys), nfev

    def odeint(self, rtol):
        rhs, args = self.rhs, self.args
        ys, info = odeint(lambda y, t: rhs(t, y, *args), self.y0,
                          np.concatenate(([0.0], self.t_eval)), rtol=rtol, atol=rtol * 1e-3,
                          full_output=True, mxstep=100000)
        return ys[1:, self.speeds], int(info["nfe"][-1])


def max_err(a, b) -> float:
    return float(np.max(np.abs(a - b)))


def compare_stretch(st: Stretch, reps: int, quick: bool) -> dict:
    ref, _ = st.ivp("DOP853", 1e-13, 1e-13)
    ref2, _ = st.ivp("Radau", 1e-11, 1e-11)
    ker = st.kernel()
    e_ker = max_err(ker, ref)
    e_half = max_err(st.kernel(refine=2), ref)
    rtols = 10.0 ** -np.arange(2.0, 11.01, 0.5)
    chosen = {}
    for label, run in (("solve_ivp LSODA", lambda r: st.ivp("LSODA", r)),
                       ("solve_ivp RK45", lambda r: st.ivp("RK45", r)),
                       ("odeint (LSODA)", st.odeint),
                       ("LSODA per 10 ms tick", lambda r: st.ivp_per_tick("LSODA", r))):
        looser = None
        for r in rtols:
            y, nfev = run(r)
            e = max_err(y, ref)
            if e <= e_ker:
                # refine between this rtol and the failing looser one: bisection in log rtol, so
                # that scipy is not held to a tolerance much tighter than equal error needs
                if looser is not None:
                    for _ in range(REFINE_STEPS):
                        mid = float(np.sqrt(r * looser[0]))
                        y_m, nfev_m = run(mid)
                        e_m = max_err(y_m, ref)
                        if e_m <= e_ker:
                            r, e, nfev = mid, e_m, nfev_m
                        else:
                            looser = (mid, e_m)
                chosen[label] = dict(rtol=r, err=e, nfev=nfev, run=run, looser=looser)
                break
            looser = (r, e)
        else:
            chosen[label] = dict(rtol=rtols[-1], err=e, nfev=nfev, run=run, looser=looser,
                                 note="never reached the kernel's error")
    fns = {"kernel": lambda: st.kernel(check=False)}
    for label, c in chosen.items():
        fns[label] = (lambda run=c["run"], r=c["rtol"]: run(r))
    times = interleaved(fns, max(3, reps // 2) if quick else reps)
    return dict(ref_check=max_err(ref, ref2), e_ker=e_ker, e_half=e_half, chosen=chosen,
                times=times, w_max=float(np.max(np.abs(ref))))


# ---------------------------------------------------------------------------------------------
# 3. numba off
# ---------------------------------------------------------------------------------------------

_NO_JIT_SCRIPT = r"""
import sys, time, numpy as np
from plant import kernel as K
d = np.load(sys.argv[1])
x, p, w, t, us, ns = d["x"].copy(), d["p"], d["w"], d["t"], d["us"], d["ns"]
out = K.new_out()
t0 = time.perf_counter()
for u, n in zip(us, ns):
    K.advance(x, p, u, int(n), out, w, t)
print(time.perf_counter() - t0)
np.save(sys.argv[2], x)
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--against", metavar="REV_OR_FILE",
                    help="also time this kernel (a git revision's plant/kernel*.py, or a file) on the "
                         "Case 1 replay, interleaved with this one")
    args = ap.parse_args(argv)
    other = load_kernel(args.against) if args.against else None
    print("command:", shlex.join([os.path.basename(sys.executable), *sys.argv]))
    print(f"load average before: {load()}  (cores: {os.cpu_count()})")

    # ---- 1. replay ------------------------------------------------------------------------
    first, log, x_final, result = record_case1()
    sim_s = sum(n for _, n in log) * first["p"][K.P_DT]
    x = replay(first, log)
    exact = np.array_equal(x, x_final)
    exact_compiled = np.array_equal(replay_compiled(first, log), x_final)   # and compiles it
    pt = Powertrain()
    pt.u[K.U_APP] = 0.8
    pt.x[K.X_LOCK1] = 1.0
    pt.x[K.X_F1] = pt.u[K.U_F1_SET] = pt.p[K.P_F_MAX]
    n_const = int(round(40.0 / pt.dt_s))

    def constant():
        xc = pt.x.copy()
        K.advance(xc, pt.p, pt.u, n_const, K.new_out(), pt.map_w, pt.map_t)

    fns = {"replay": lambda: replay(first, log), "compiled": lambda: replay_compiled(first, log),
           "constant": constant}
    if other is not None:
        other_fn = _make_replay_compiled(other.advance)
        outs_this, outs_other = np.zeros((len(log), K.N_OUT)), np.zeros((len(log), other.N_OUT))
        x_this = replay_compiled(first, log, outs=outs_this)
        x_other = replay_compiled(first, log, other, other_fn, outs_other)    # and compiles it
        fns["against"] = lambda: replay_compiled(first, log, other, other_fn)
    t = interleaved(fns, args.reps)
    print(f"\n1. kernel.advance, real-time factor at the {first['p'][K.P_DT] * 1e3:.1f} ms step "
          f"(best of {args.reps}, median in brackets)")
    print(f"   {'run':58s} {'sim s':>6s} {'wall ms':>8s} {'x real time':>18s}")
    for key, label, s in (
        ("replay", f"Case 1 replay, {len(log)} calls of {TICK_STEPS} steps (as the rig)", sim_s),
        ("compiled", "Case 1 replay, the loop over ticks compiled (kernel alone)", sim_s),
        ("constant", "APP 0.8, 1st gear, C1 locked, one call of 40 s", 40.0),
    ):
        b, m = min(t[key]), statistics.median(t[key])
        print(f"   {label:58s} {s:6.1f} {b * 1e3:8.1f} {s / b:9.0f} ({s / m:6.0f})")
    print(f"   replay ends in the lockstep's final state bit for bit: {exact} (loop compiled: {exact_compiled})")
    n_steps = sim_s / first["p"][K.P_DT]
    for key, label in (("compiled", "the kernel alone"), ("replay", "as the rig calls it")):
        rtf = sim_s / min(t[key])
        print(f"   {label}: {min(t[key]) / n_steps * 1e9:.0f} ns/step, {rtf:.0f}x real time; "
              f"goal >= {GOAL_RTF:.0f}x: {'met' if rtf >= GOAL_RTF else 'NOT met'} ({rtf / GOAL_RTF:.2f} of the goal)")
    print(f"   entering numba from Python, per 10 ms tick: "
          f"{(min(t['replay']) - min(t['compiled'])) / len(log) * 1e6:.2f} us")
    if other is not None:
        b_this, b_other = min(t["compiled"]), min(t["against"])
        m_this, m_other = statistics.median(t["compiled"]), statistics.median(t["against"])
        same_x = x_this.shape == x_other.shape and np.array_equal(x_this, x_other)
        same_out = outs_this.shape == outs_other.shape and np.array_equal(outs_this, outs_other)
        dx = float(np.max(np.abs(x_this - x_other))) if x_this.shape == x_other.shape else float("nan")
        print(f"   against {args.against} (loop compiled, interleaved): {b_other / n_steps * 1e9:.1f} "
              f"ns/step beside this kernel's {b_this / n_steps * 1e9:.1f}; this one {b_other / b_this:.3f}x "
              f"as fast (medians {m_other / m_this:.3f}x)")
        print(f"   same final state bit for bit: {same_x} (largest |dx| {dx:.1e}); "
              f"same aggregates every call: {same_out}")
        if (other.N_INPUT, other.N_STATE) != (K.N_INPUT, K.N_STATE):
            print(f"   (that kernel has {other.N_INPUT} inputs and {other.N_STATE} states, this one "
                  f"{K.N_INPUT} and {K.N_STATE}: it reads today's inputs otherwise, so the two drives "
                  "differ and the ratio compares unlike work)")

    # ---- 2. against scipy -----------------------------------------------------------------
    stretches = [
        Stretch("1st gear, C1 locked, 10 s (4 DoF)", 10.0, True, app=0.2, v0_m_s=2.8,
                w_e0_rpm=None, f1=6000.0),
        Stretch("launch, C1 slipping at 1800 N, 1 s (5 DoF)", 1.0, False, app=0.8, v0_m_s=0.5,
                w_e0_rpm=2500.0, f1=1800.0),
    ]
    print("\n2. the same ODE in scipy, each method at the loosest rtol (atol = 1e-3 rtol) whose "
          "error is <= the kernel's;\n   error = largest speed error at the 10 ms samples against "
          "DOP853 rtol 1e-13 [rad/s]")
    vs_lsoda = []
    for st in stretches:
        st.kernel()      # compile the RHS and warm up
        st.ivp("LSODA", 1e-3)
        res = compare_stretch(st, args.reps, args.quick)
        tk = min(res["times"]["kernel"])
        print(f"\n   {st.name}: APP {st.app}, {st.n_samples} samples; speeds up to "
              f"{res['w_max']:.0f} rad/s; reference cross-check (Radau 1e-11): "
              f"{res['ref_check']:.1e} rad/s")
        print(f"   kernel at half the step: error {res['e_half']:.2e} (ratio "
              f"{res['e_ker'] / res['e_half']:.2f}; 4 = second order, so the ODE here is the kernel's)")
        print(f"   {'method':20s} {'rtol':>8s} {'error':>9s} {'f evals':>8s} {'wall ms':>9s} "
              f"{'(median)':>9s} {'kernel faster':>13s}")
        print(f"   {'kernel 0.1 ms':20s} {'-':>8s} {res['e_ker']:9.2e} "
              f"{st.n_samples * TICK_STEPS:8d} {tk * 1e3:9.2f} "
              f"({statistics.median(res['times']['kernel']) * 1e3:7.2f}) {'1.0x':>13s}")
        for label, c in res["chosen"].items():
            tm = min(res["times"][label])
            print(f"   {label:20s} {c['rtol']:8.1e} {c['err']:9.2e} {c['nfev']:8d} {tm * 1e3:9.2f} "
                  f"({statistics.median(res['times'][label]) * 1e3:7.2f}) {tm / tk:12.1f}x"
                  + (f"  {c['note']}" if "note" in c else ""))
            if c["looser"] is not None:
                print(f"   {'':20s} (rtol {c['looser'][0]:.1e} gives {c['looser'][1]:.2e}: "
                      "above the kernel's error)")
            if label == "solve_ivp LSODA":
                vs_lsoda.append(tm / tk)
    worst = min(vs_lsoda)
    print(f"\n   goal: kernel >= {GOAL_VS_LSODA:.0f}x faster than LSODA at equal error: "
          f"{'met' if worst >= GOAL_VS_LSODA else 'NOT met'} (lowest {worst:.1f}x)")

    # ---- 3. numba off -----------------------------------------------------------------------
    start = len(log) // 10                 # 4.0 s into Case 1: launch done, 1st gear, shifting soon
    ticks = 20                             # 0.2 s
    x_start = replay(first, log, upto=start)
    part = log[start:start + ticks]
    part_s = sum(n for _, n in part) * first["p"][K.P_DT]

    def jit_part():
        replay(first, part, x=x_start.copy())

    def py_part():
        xx, out = x_start.copy(), K.new_out()
        for u, n in part:
            K.advance.py_func(xx, first["p"], u, n, out, first["w"], first["t"])
        return xx

    x_py, x_jit = py_part(), replay(first, part, x=x_start.copy())   # also warms up the dispatchers
    tj = timed(jit_part, args.reps)
    tp = timed(py_part, 1 if args.quick else 3)
    with tempfile.TemporaryDirectory() as tmp:
        npz = Path(tmp) / "part.npz"
        np.savez(npz, x=x_start, p=first["p"], w=first["w"], t=first["t"],
                 us=np.array([u for u, _ in part]), ns=np.array([n for _, n in part]))
        env = dict(os.environ, NUMBA_DISABLE_JIT="1")
        proc = subprocess.run([sys.executable, "-c", _NO_JIT_SCRIPT, str(npz), str(Path(tmp) / "x")],
                              capture_output=True, text=True, env=env, check=True)
        t_nojit = float(proc.stdout.strip().splitlines()[-1])
        x_nojit = np.load(Path(tmp) / "x.npy")
    bj = min(tj)
    print(f"\n3. numba off, {part_s:.1f} s of the Case 1 replay from t = {start * 0.01:.1f} s "
          f"(real-time factor = simulated s / wall s)")
    print(f"   {'kernel':44s} {'wall ms':>9s} {'x real time':>11s} {'slower':>8s} {'max |dx|':>9s}")
    for label, w, xx in (("numba (as shipped)", bj, x_jit),
                         ("advance.py_func (inner helpers compiled)", min(tp), x_py),
                         ("NUMBA_DISABLE_JIT=1 (all Python)", t_nojit, x_nojit)):
        print(f"   {label:44s} {w * 1e3:9.2f} {part_s / w:11.2f} {w / bj:7.0f}x "
              f"{float(np.max(np.abs(xx - x_jit))):9.1e}")
    print(f"\nload average after: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
