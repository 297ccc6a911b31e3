"""Benchmarks, each reported next to a baseline measured in the same run on the same machine.

    python tools/bench.py [--quick] [--out docs/bench.md]

A full run prints every figure and writes them to ``docs/bench.md`` (README links it), headed by the CPU, its
cores and the date; ``--quick`` is a smoke test of the sections and writes nothing.

1. Controller time per period at paper size (N = 101, K = 33, 10 FISTA iterations, complex basis),
   median µs back to back and inside the paper run, against a plain numpy FISTA that takes the spectral
   norm by SVD every period.  Targets: ≤ 20 µs back to back, ≤ 30 µs inside a run.  Then the exact
   path's 101-period run, first in a process against repeated (the period maps shared).
2. Loop time per FMU communication step (the whole closed loop, controller included, divided by
   the number of steps), the period stepped in C and from Python, against a bare fmpy loop (setReal,
   doStep, getReal) on the same FMU and the C stepping alone.  Target: ≤ 1 µs per step.  The fixed cost
   of a period: the per-period intercept of a line fitted over L = 100 … 1600 to the paper run's ms per
   period (FMU, channel on, timed over its periods alone), with the channel off, and against the same fit
   of the period's C calls alone (the FISTA kernel, the CS stepper).  Target: ≤ 0.15 ms.  Then Model
   Exchange per period against fmpy's CVode on the same FMU, and Model Exchange against Co-Simulation on the
   same exported FMUs (a two-mass model, a DC motor; target ≤ 3×), CVODE alone beside.
3. Sparse codec: encode + frame + parse + decode µs per packet against a naive numpy + pymavlink round
   trip (target ≤ 25 µs), and the θ payload bits per period at the paper default for each index coding
   against the bound ⌈log2 C(n,s)⌉ + s·b.
4. Receive path (``channel.receive.Receiver``): µs per datagram for the genuine θ[50] frame, signed
   and unsigned, and for hostile datagrams (the attacker's kinds), against ``FrameCodec.parse`` of the
   same bytes alone — what the checks beyond parsing cost, and what a forged datagram costs a node.
5. The verdict's open loop: ``cosim run paper`` without it, with it from the disk cache, and computed (target
   ≤ 5 % of the run from the cache).  Recording and memory: ``cosim run paper`` as a whole process with its
   rerun recording against the same with ``--no-rerun``, at 101 and 10 000 periods; the peak RSS of the run
   at both lengths.
   Targets: recording ≤ 15 % of the run; RSS at 10 000 periods within 20 % of the 101-period run's.
6. Sweeps (``cosim.sweep``): runs/s of exact-path paper points (101 periods, channel on) on a warm local
   pool of 1 worker against one of every core, interleaved rounds; the same points on a Dask
   ``LocalCluster``; the per-task cost of each engine on a task that does nothing (Dask's also per item in
   its batches); and ``cosim sweep`` as a whole process on the local pool against ``--dask local``
   (cluster start included) and a one-point sweep on each (what the command costs beside its runs),
   interleaved rounds, the two tables the same.
   Targets: ≥ 1.7× the 1-worker rate on 2 cores; Dask's whole command ≤ 1.2× the pool's.
7. ``cosim reproduce --out <tmp>`` as a whole process on the default engine (a local pool over every core)
   against ``--workers 1``, interleaved rounds; the two reports must be identical.  Targets: ≥ 1.7× the
   1-worker run and ≤ 45 s on 2 cores.
8. The ℓ1 certificate (``cosim.studies.stability.l1``): the envelope of a 300-period cold-started run along
   its draws (T = 10 and 100 iterations) and the worst-case small-gain margin, against the run it bounds
   (the exact path, θ̂ = θ), interleaved rounds: what proving a run costs next to running it.
9. The fleet (``cosim.fleet``): 100 paper loops on the exact path, 100 periods each, through one
   ``shared_fifo`` medium of 1 Mbit/s, against the same 100 loops run one after another on private
   links of 1 Mbit/s, interleaved rounds.  Target: ≤ 1.5× (the medium's scheduling must not dominate).
10. Packetized predictive control (``cosim.control.ppc``): the controller's plan per period at H = 4 (ℓ1,
   50 iterations, complex basis: a 404-coefficient problem) with the C kernel's blocks of groups against the
   numpy FISTA with the same blocks, on the paper run's states; and the plan against one period's θ[k] at
   the same iterations (what a horizon costs the controller).
11. Start-up: ``cosim --help`` and ``cosim keys --help`` as whole processes (the console script, as a user types
   them) against ``python -c pass``, interleaved rounds: what the command line costs before any command runs.
   Target: ≤ 0.2 s each.
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def median_us(fn, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    return float(np.median(samples)) / 1e3


def plain_numpy_fista(Phi, alpha, mu, iterations, theta0):
    """The textbook version: L by SVD each period, fresh arrays every iteration."""
    L = 2.0 * np.linalg.norm(Phi, 2) ** 2
    theta = theta0.copy()
    y, t = theta.copy(), 1.0
    for _ in range(iterations):
        z = y - (2.0 / L) * (Phi.T @ (Phi @ y - alpha))
        new = np.empty_like(z)
        new[0] = np.sign(z[0]) * max(abs(z[0]) - mu / L, 0.0)
        a, b = z[1::2], z[2::2]
        norm = np.hypot(a, b)
        scale = np.where(norm > 0, np.maximum(1.0 - np.sqrt(2.0) * mu / L / np.where(norm > 0, norm, 1.0), 0.0), 0.0)
        new[1::2], new[2::2] = a * scale, b * scale
        t_next = (1.0 + np.sqrt(1.0 + 4.0 * t * t)) / 2.0
        y = new + ((t - 1.0) / t_next) * (new - theta)
        theta, t = new, t_next
    return theta


def bench_controller(repeats: int):
    from cosim.config import resolve
    from cosim.control.controller import Controller
    from cosim.assemble import build_plant_model, control_settings, reference_function
    from cosim.loop import run
    from cosim.model.lti import PeriodModel
    cfg = resolve("paper", overrides={"plant.model": "exact"})
    states = run(cfg).x  # a realistic state sequence of the paper run
    plant, _, dac = build_plant_model(cfg)
    ctrl = Controller(PeriodModel(plant, dac), control_settings(cfg), reference_function(cfg), seed=0)
    samples = []
    for rep in range(max(1, repeats // len(states))):
        for k, x in enumerate(states):
            samples.append(median_us(lambda: ctrl.step(k, x), 1))
    ours = float(np.median(samples))
    idx = ctrl.draw_samples()
    Phi, alpha = ctrl.G[idx], ctrl.reference_samples(0)[idx] - ctrl.H[idx] @ states[50]
    theta0 = np.zeros(Phi.shape[1])
    base = median_us(lambda: plain_numpy_fista(Phi, alpha, cfg["control.mu"], 10, theta0), repeats)
    native = "C kernel" if ctrl.solve.__module__.startswith("cosim.control.native") else "numpy (no C compiler)"
    inside = float(np.median([run(resolve("paper")).summary()["controller_median_us"] for _ in range(5)]))
    print(f"controller per period      {ours:8.1f} µs median back to back ({native}; target ≤ 20 µs); inside the "
          f"paper run (FMU, channel on) {inside:.1f} µs (target ≤ 30 µs)")
    print(f"plain numpy FISTA + SVD    {base:8.1f} µs median  → ours is {base / ours:.1f}× faster")


def bench_exact_setup(rounds: int = 5):
    """A 101-period exact run, first in a fresh process (the period maps are built) against the same run
    repeated in that process (the maps are shared), interleaved over fresh processes."""
    import subprocess
    import sys
    code = ("import time; from cosim import resolve, run; c = resolve('paper', overrides={'plant.model': 'exact', "
            "'sim.open_loop': False}); t = []\nfor _ in range(4):\n t0 = time.perf_counter(); run(c); "
            "t.append(time.perf_counter() - t0)\nprint(t[0], min(t[1:]))")
    first, again = zip(*(map(float, subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                                   check=True).stdout.split()) for _ in range(rounds)))
    f, a = float(np.median(first)), float(np.median(again))
    print(f"exact path, 101 periods    {a * 1e3:8.1f} ms repeated in a process (maps shared) → the first run, which "
          f"builds them, {f * 1e3:.1f} ms ({f / a:.1f}×); median of {rounds} processes")


def bench_loop(periods: int, rounds: int = 5):
    """The closed loop per FMU step, the CS period stepped in C and from Python, against a bare fmpy loop on
    the same FMU — interleaved A B C A B C ..., median of ``rounds``."""
    import fmpy
    from fmpy.fmi2 import FMU2Slave
    from cosim.config import resolve
    from cosim.plant.build import build_plant_fmu
    from cosim.loop import run
    cfg = resolve("paper", overrides={"sim.periods": periods, "sim.open_loop": False})
    L, T = cfg["sim.steps_per_period"], cfg["sim.period"]
    steps = periods * L

    def loop(stepping):
        c = cfg.replace(**{"plant.stepping": stepping})
        t0 = time.perf_counter()
        res = run(c)
        return (time.perf_counter() - t0) / steps * 1e6, res.extra.get("plant_stepping")

    path = build_plant_fmu("2.0")
    md = fmpy.read_model_description(str(path))
    unzip = fmpy.extract(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}

    def bare():
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier)
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        h = T / L
        u = np.sin(np.arange(steps) * h)
        t0 = time.perf_counter()
        for i in range(steps):
            fmu.setReal([vr["u"]], [u[i]])
            fmu.doStep(i * h, h)
            fmu.getReal([vr["y"]])
        us = (time.perf_counter() - t0) / steps * 1e6
        fmu.terminate()
        fmu.freeInstance()
        return us

    def c_alone():
        """The C period stepper by itself (setReal, setRealInputDerivatives, doStep, getReal per step),
        fed the DAC program of a fixed θ: the floor of the FMU's own work."""
        from cosim.assemble import build_plant_model, make_plant
        from cosim.plant.interface import DacOutput
        plant_ss, basis, dac = build_plant_model(cfg)
        node = make_plant(cfg, plant_ss, dac)
        node.state()
        if node.stepper is None:
            node.close()
            return float("nan")
        u = DacOutput.of(dac, np.sin(np.arange(basis.n_coeffs, dtype=float)) * 0.1)
        t0 = time.perf_counter()
        for k in range(periods):
            node.stepper.period(k, L, T / L, u.values, u.slopes, True)
        us = (time.perf_counter() - t0) / steps * 1e6
        node.close()
        return us

    c_us, py_us, bare_us, alone_us, how = [], [], [], [], None
    for _ in range(rounds):
        us, how = loop("auto")
        c_us.append(us)
        py_us.append(loop("python")[0])
        bare_us.append(bare())
        alone_us.append(c_alone())
    c, py, b, a = (float(np.median(v)) for v in (c_us, py_us, bare_us, alone_us))
    print(f"closed loop per FMU step   {c:8.2f} µs  stepped {how}; {steps} steps, FOH (setReal + "
          "setRealInputDerivatives + doStep + getReal), controller and metrics included; "
          f"the loop {c * steps / 1e6:.3f} s")
    print(f"  the same, from Python    {py:8.2f} µs  → C/Python {c / py:.2f}")
    print(f"bare fmpy loop per step    {b:8.2f} µs  (setReal, doStep, getReal) → closed loop (C) / bare {c / b:.2f}")
    print(f"C stepping alone per step  {a:8.2f} µs  (the same FMU calls, no loop around them) → closed loop / C alone "
          f"{c / a:.1f}; median of {rounds} interleaved rounds")


def _period_fit(ms_by_L: dict[int, float]) -> tuple[float, float]:
    """(intercept ms, slope µs per step) of the least-squares line through ms per period against L."""
    Ls = sorted(ms_by_L)
    a, b = np.linalg.lstsq(np.vstack([np.ones(len(Ls)), Ls]).T, [ms_by_L[L] for L in Ls], rcond=None)[0]
    return float(a), float(b) * 1e3


def bench_period_cost(periods: int = 400, rounds: int = 3, Ls: tuple[int, ...] = (100, 200, 400, 800, 1600)):
    """The fixed cost of a period: the paper run (built-in FMU, the channel on: every frame built, parsed and
    accounted) timed over its periods alone (from period 10 to the last, by the loop's own on_period hook: no
    set-up, no verdict) at each L, the per-period intercept of a line fitted over L; the same with the channel
    off; and the period's two C calls alone (``Controller.step``'s FISTA kernel and the CS stepper's
    ``period``, on the same plant and states), fitted the same way — the C floor.  Interleaved rounds, medians.
    Target: an intercept ≤ 0.15 ms."""
    from cosim.config import resolve
    from cosim.control.controller import Controller
    from cosim.loop import prepare, run
    from cosim.model.basis import real_coordinates
    from cosim.plant.interface import DacOutput
    skip = 10

    def loop_ms(L: int, channel: bool) -> float:
        cfg = resolve("paper", overrides={"sim.periods": periods, "sim.open_loop": False,
                                          "sim.steps_per_period": L, "channel.enabled": channel})
        stamps: list[float] = []
        res = run(cfg, setup=prepare(cfg), on_period=lambda k, r: stamps.append(time.perf_counter()))
        if res.verdict != "ok" or res.extra.get("plant_stepping", "").split()[0] != "C":
            raise RuntimeError(f"bench period cost at L = {L}: verdict {res.verdict}, {res.extra.get('plant_stepping')}")
        return (stamps[-1] - stamps[skip]) / (len(stamps) - 1 - skip) * 1e3

    def floor_ms(L: int) -> float:
        cfg = resolve("paper", overrides={"sim.periods": periods, "sim.open_loop": False, "sim.steps_per_period": L})
        setup = prepare(cfg)
        xs = run(cfg.replace(**{"plant.model": "exact"}), keep="vectors").x           # the run's states
        def controller():
            return Controller(setup.model, setup.settings, setup.reference, cfg["sim.seed"])
        plant, dac, tau = setup.plant, setup.dac, setup.dac.step
        u = DacOutput.of(dac, real_coordinates(controller().step(0, xs[0]), setup.basis.kind))   # a θ of the run
        ctrl, t0 = controller(), 0.0
        for k in range(periods):
            if k == skip:
                t0 = time.perf_counter()
            ctrl.step(k, xs[k % len(xs)])
            plant.stepper.period(k, L, tau, u.values, u.slopes, True)
        ms = (time.perf_counter() - t0) / (periods - skip) * 1e3
        plant.close()
        return ms

    on, off, floor = {L: [] for L in Ls}, {L: [] for L in Ls}, {L: [] for L in Ls}
    for _ in range(rounds):
        for L in Ls:
            on[L].append(loop_ms(L, True))
            off[L].append(loop_ms(L, False))
            floor[L].append(floor_ms(L))
    (a, b), (a_off, b_off), (a0, b0) = (_period_fit({L: float(np.median(v[L])) for L in Ls}) for v in (on, off, floor))
    per = ", ".join(f"{float(np.median(on[L])):.3f}" for L in Ls)
    print(f"fixed cost of a period     {a:8.3f} ms + {b:.3f} µs per FMU step (target ≤ 0.15 ms): the paper run, FMU, "
          f"channel on, over its periods alone; ms per period at L = {', '.join(map(str, Ls))}: {per}")
    print(f"  channel off              {a_off:8.3f} ms + {b_off:.3f} µs per step → the emulated network "
          f"{(a - a_off) * 1e3:.0f} µs per period")
    print(f"  the C calls alone        {a0:8.3f} ms + {b0:.3f} µs per step (the FISTA kernel and the CS stepper) → "
          f"the period's fixed cost is {a / a0:.1f}× its C floor; {periods} periods, median of {rounds} interleaved rounds")


def bench_me(periods: int = 10, rounds: int = 3):
    """Model Exchange on the built-in plant, FOH, the paper's L = 800: our master (exponential knot steps,
    ``cosim.plant.me_exponential``; CVODE where they do not apply) against fmpy's ``simulate_fmu`` with CVode on the same FMU
    and the same input u(t) given as a table at the knots, its default tolerance (it neither stops at the
    knots nor follows u between its output points), interleaved; both against the exact solution."""
    import fmpy
    from cosim.config import resolve
    from cosim.loop import run
    from cosim.plant.build import build_plant_fmu
    base = {"sim.periods": periods, "sim.open_loop": False}
    cfg = resolve("paper", overrides={**base, "plant.model": "fmu", "plant.interface": "me"})
    exact = run(resolve("paper", overrides={**base, "plant.model": "exact"}), keep="traces")
    L, T = cfg["sim.steps_per_period"], cfg["sim.period"]
    t = np.concatenate([k * T + np.arange(L + 1) * T / L for k in range(periods)])
    u = np.concatenate([tr.u for tr in exact.traces])
    y_exact = np.concatenate([tr.y for tr in exact.traces])
    signals = np.array(list(zip(t, u)), dtype=[("time", np.float64), ("u", np.float64)])
    path = str(build_plant_fmu("2.0"))

    def ours():
        t0 = time.perf_counter()
        res = run(cfg, keep="traces")
        ms = (time.perf_counter() - t0) / periods * 1e3
        return ms, float(np.max(np.abs(np.concatenate([tr.y for tr in res.traces]) - y_exact))), res

    def theirs():
        t0 = time.perf_counter()
        out = fmpy.simulate_fmu(path, fmi_type="ModelExchange", solver="CVode",
                                stop_time=periods * T, output_interval=T / L, input=signals, output=["y"])
        ms = (time.perf_counter() - t0) / periods * 1e3
        y = np.interp(t, out["time"], out["y"])
        return ms, float(np.max(np.abs(y - y_exact)))

    a, b, how = [], [], None
    for _ in range(rounds):
        ms, err_a, res = ours()
        a.append(ms)
        how = res.extra.get("plant_stepping")
        ms_b, err_b = theirs()
        b.append(ms_b)
    ma, mb = float(np.median(a)), float(np.median(b))
    print(f"Model Exchange per period  {ma:8.1f} ms  ({how}; FOH, L = {L}, {periods} periods, max |y − y_exact| "
          f"{err_a:.1e}) → fmpy's CVode without knot stops {mb:.1f} ms, max error {err_b:.1e}: ours/fmpy "
          f"{ma / mb:.2f}; median of {rounds} interleaved rounds")


def bench_me_against_cs(periods: int = 2, rounds: int = 3):
    """Model Exchange against Co-Simulation on the same exported FMU (PythonFMU3, FMI 3.0; its CS
    ``do_step`` integrates with RK4 at h ≤ 1e-3 inside the FMU): the two-mass model (4 states) and the DC
    motor (2 states, 5 ms electrical time constant) of ``tests.plant.exported_fmus``, ZOH at the paper's
    T and L = 808 (a CS grid the controller's samples fall on), a fixed θ, interleaved rounds; ME by the
    default exponential knot steps and by CVODE alone, all against the exact ZOH response (expm of (A, b))."""
    import tempfile
    from pathlib import Path
    from scipy.linalg import expm
    from cosim.model.basis import Basis
    from cosim.model.dac import Dac
    from cosim.plant.fmu import FmuPlant
    from cosim.plant.interface import DacOutput
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))     # the repository: tests.plant.exported_fmus
    from tests.plant.exported_fmus import LINEAR_MODELS, build_linear
    T, L = 2 * np.pi, 808
    dac = Dac(Basis(T, 50, "real"), "zoh", L)
    theta = np.random.default_rng(0).normal(size=dac.basis.n_coeffs) * 0.1
    u = DacOutput.of(dac, theta)
    with tempfile.TemporaryDirectory() as tmp:
        for name, (states, A, b, out) in LINEAR_MODELS.items():
            fmu = build_linear(name, Path(tmp))
            n = len(states)
            M = np.zeros((n + 1, n + 1))
            M[:n, :n], M[:n, n] = np.array(A) * dac.step, np.array(b) * dac.step
            E, x, exact = expm(M), np.zeros(n), [0.0]
            for _ in range(periods):
                for v in u.values:
                    x = E[:n] @ np.r_[x, v]
                    exact.append(x[out])
            exact = np.array(exact)

            def one(interface, solver="auto"):
                plant = FmuPlant(str(fmu), dac, interface=interface, solver=solver)
                t0 = time.perf_counter()
                y = [plant.advance(k, u).y[(k > 0):] for k in range(periods)]
                ms = (time.perf_counter() - t0) / periods * 1e3
                evals = plant.me.kernel.d.rhs_evals / periods if interface == "me" and plant.me.kernel else None
                plant.close()
                return ms, float(np.max(np.abs(np.concatenate(y) - exact))), evals

            runs = {"cs": [], "auto": [], "bdf": []}
            for _ in range(rounds):
                runs["cs"].append(one("cs"))
                runs["auto"].append(one("me", "auto"))
                runs["bdf"].append(one("me", "bdf"))
            c, m, b = (float(np.median([r[0] for r in runs[key]])) for key in ("cs", "auto", "bdf"))
            print(f"ME against CS, {name:8s}  {m:8.1f} ms per period ME (exponential knot steps, {runs['auto'][0][2]:.0f} "
                  f"right-hand sides, max |y − exact| {runs['auto'][0][1]:.1e}) → CS {c:.1f} ms (max |y − exact| "
                  f"{runs['cs'][0][1]:.1e}): ME/CS {m / c:.2f} (target ≤ 3); CVODE alone (plant.solver = 'bdf') "
                  f"{b:.1f} ms, {runs['bdf'][0][2]:.0f} right-hand sides, max |y − exact| {runs['bdf'][0][1]:.1e}: "
                  f"ME/CS {b / c:.1f}; median of {rounds} interleaved rounds")


def bench_codec(repeats: int):
    from channel.codec import CodecConfig, decode, encode, entropy_bound_bits, index_bits, index_space
    from channel.framing import FrameCodec
    from channel.receive import Reassembler
    from cosim.config import resolve
    from cosim.loop import run
    result = run(resolve("paper", overrides={"plant.model": "exact"}))
    thetas = result.theta[10:]
    fc = FrameCodec()
    for coding, b in (("uniform", 12), ("float32", 32)):
        cfg = CodecConfig(value_coding=coding, value_bits=b if coding == "uniform" else 12)
        theta = result.theta[50]

        def round_trip():
            packet = encode(theta, "complex", cfg)
            reasm = Reassembler()
            reasm.reset(50)
            for frame in fc.control_frames(50, packet):
                got = reasm.add(fc.parse(frame))
            decode(got[1][0][0])
        ours_r, naive_r = [], []
        for _ in range(5):                          # interleaved rounds: A B A B …
            ours_r.append(median_us(round_trip, max(1, repeats // 5)))
            naive_r.append(_naive_round_trip_us(theta, max(1, repeats // 5)))
        ours, naive_us = float(np.median(ours_r)), float(np.median(naive_r))
        print(f"codec {coding:8s} round trip {ours:8.1f} µs per packet (encode + frame + parse + decode; target "
              f"≤ 25 µs) → the naive numpy + pymavlink round trip {naive_us:.1f} µs is {naive_us / ours:.1f}× slower")
    n = index_space(result.config.n_coeffs, "complex")
    print(f"θ payload bits per period at the paper default (uniform b = 12, mean over k = 10..100, n = {n}):")
    bound = np.mean([entropy_bound_bits(n, encode(t, "complex", CodecConfig(value_coding="uniform")).n_support, 12)
                     + _extra_values(t) * 12 for t in thetas])
    for ic in ("fixed", "bitmap", "enumerative", "auto"):
        bits = np.mean([encode(t, "complex", CodecConfig(index_coding=ic, value_coding="uniform")).data_bits
                        for t in thetas])
        print(f"  {ic:12s} {bits:7.1f} bits   (bound ⌈log2 C(n,s)⌉ + V·b = {bound:.1f}; excess {bits - bound:+.1f})")
    _ = index_bits


def _naive_round_trip_us(theta, repeats: int) -> float:
    """The baseline a first version would write: uint8 indices and float32 values from numpy, packed and
    parsed by the pymavlink-generated dialect (no bit packing, no checks beyond pymavlink's)."""
    from channel.dialect import cosim_ncs as dialect
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = dialect.MAVLink(None)

    def round_trip():
        half = np.asarray(theta)[(len(theta) - 1) // 2:]
        idx = np.flatnonzero(half).astype(np.uint8)
        data = idx.tobytes() + np.concatenate([half[idx].real, half[idx].imag]).astype(np.float32).tobytes()
        msg = mav.sparse_control_encode(0, len(theta), 0, 0, 0, 32, len(idx), 1.0, 8 * len(data), 0, 1,
                                        list(data) + [0] * (235 - len(data)))
        got = rx.parse_buffer(msg.pack(mav))[0]
        raw = bytes(got.data)
        n = got.n_support
        vals = np.frombuffer(raw[n:n + 8 * n], dtype=np.float32)
        out = np.zeros(len(half), dtype=complex)
        out[np.frombuffer(raw[:n], dtype=np.uint8)] = vals[:n] + 1j * vals[n:]
    return median_us(round_trip, repeats)


def bench_receive(repeats: int):
    import socket
    from channel.attack import ALL_KINDS, run_attack
    from channel.codec import CodecConfig, encode
    from channel.framing import FrameCodec, FrameError
    from channel.receive import Expected, Receiver
    from cosim.config import resolve
    from cosim.loop import run
    theta = run(resolve("paper", overrides={"plant.model": "exact"})).theta[50]
    key = bytes(range(32))
    expected = Expected("SPARSE_CONTROL", (1, 1), 101, "complex", CodecConfig())
    for signed in (False, True):
        frame = FrameCodec(signing_key=key if signed else None).control_frames(50, encode(theta, "complex",
                                                                                          CodecConfig()))[0]

        # fresh endpoints, built outside the timing (a second feed of the same bytes is a copy)
        parsers = iter([FrameCodec(signing_key=key if signed else None) for _ in range(repeats)])
        receivers = [Receiver(expected, key if signed else None) for _ in range(repeats)]
        for r in receivers:
            r.begin(50)
        receivers = iter(receivers)

        def parse_only():
            next(parsers).parse(frame)

        def receive():
            assert next(receivers).feed(frame).kind == "complete"
        base, ours = median_us(parse_only, repeats), median_us(receive, repeats)
        print(f"receive θ[50] {'signed  ' if signed else 'unsigned'}  {ours:7.1f} µs per datagram "
              f"(parse alone {base:.1f} µs → ratio {ours / base:.2f}; checks, reassembly and decode included)")
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    run_attack([sink.getsockname()], n_coeffs=101, basis="complex", n_states=2, count=20 * len(ALL_KINDS),
               duration_s=10, rate_hz=0, seed=1, period_wall_s=1e9)
    hostile = []
    while True:
        try:
            hostile.append(sink.recv(65535))
        except BlockingIOError:
            break
    sink.close()
    rx = Receiver(expected)
    rx.begin(0)
    parser = FrameCodec()

    def parse_all():
        for d in hostile:
            try:
                parser.parse(d)
            except FrameError:
                pass

    def feed_all():
        for d in hostile:
            rx.feed(d)
    base, ours = median_us(parse_all, max(3, repeats // 20)), median_us(feed_all, max(3, repeats // 20))
    print(f"receive hostile mix      {ours / len(hostile):7.1f} µs per datagram over {len(hostile)} of every attack "
          f"kind (parse alone {base / len(hostile):.1f} µs → ratio {ours / base:.2f})")


#: ``cosim ARGS`` that reports its own peak RSS on stderr when it ends
_CLI = ("import resource, sys; from cosim.entry import exit_after, main; rc = main(sys.argv[1:]); "
        "print('maxrss_kb', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr); exit_after(rc)")


def _timed_cosim(args: list[str]) -> tuple[float, int]:
    """``cosim ARGS`` as a whole process (through the entry point, as the command runs): wall s and the
    process's peak RSS (KB); raises with its stderr if it fails."""
    import subprocess
    import sys
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CLI, *args], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr)
    return wall, int(proc.stderr.rsplit("maxrss_kb", 1)[1].split()[0])


def _cli_run(periods: int, out: str, record: bool) -> tuple[float, int, dict]:
    """``cosim run paper`` as a whole process: wall s, the run process's peak RSS (KB), summary.json."""
    import json
    wall, rss = _timed_cosim(["run", "paper", "--quiet", "--out", out, "--set", f"sim.periods={periods}",
                              *([] if record else ["--no-rerun"])])
    with open(f"{out}/summary.json") as f:
        return wall, rss, json.load(f)


def bench_open_loop(rounds: int, periods: int = 2000):
    """The verdict's open loop as a share of ``cosim run paper --no-rerun`` (whole processes, interleaved):
    sim.open_loop = false against the open loop from the disk cache (``cosim.open_loop_cache``, a warm entry)
    and against it computed (the cache off).  Target: ≤ 5 % of the run."""
    import os
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        common = ["run", "paper", "--quiet", "--no-rerun", "--out", tmp + "/out", "--set", f"sim.periods={periods}"]
        env = dict(os.environ)
        os.environ["COSIM_OPEN_LOOP_CACHE"] = tmp + "/cache"
        try:
            _timed_cosim(common)                      # the entry the cached rounds read
            off, cached, computed = [], [], []
            for _ in range(rounds):
                off.append(_timed_cosim(common + ["--set", "sim.open_loop=false"])[0])
                cached.append(_timed_cosim(common)[0])
                os.environ["COSIM_OPEN_LOOP_CACHE"] = "off"
                computed.append(_timed_cosim(common)[0])
                os.environ["COSIM_OPEN_LOOP_CACHE"] = tmp + "/cache"
        finally:
            os.environ.clear()
            os.environ.update(env)
    o, c, n = (float(np.median(v)) for v in (off, cached, computed))
    print(f"open loop for the verdict  {c:8.2f} s `cosim run paper` ({periods} periods) with it from the disk cache → "
          f"without it {o:.2f} s: +{(c / o - 1) * 100:.1f} % (target ≤ 5 %); computed (cache off) {n:.2f} s: "
          f"+{(n / o - 1) * 100:.1f} %; median of {rounds} interleaved rounds")


def bench_recording(rounds: int, long_periods: int = 2000, rss_periods: int | None = 10_000):
    """The CLI run with its rerun recording against the same run with --no-rerun, whole processes,
    interleaved A B A B …, at the paper's 101 periods and at ``long_periods`` (``rounds`` each), and one round
    of each at ``rss_periods`` for the peak RSS of the run process (and the writer's) against the 101-period
    run's.  Targets (issue 30): recording ≤ 30 % of the run at 101 periods and ≤ 15 % at 2000, with a free
    core; peak RSS at ``rss_periods`` within 20 % of the 101-period run's."""
    import os
    import tempfile
    target = {101: 30}
    with tempfile.TemporaryDirectory() as tmp:
        _cli_run(101, f"{tmp}/warm", True)                 # build caches, page cache
        rss = {}
        lengths = [(101, rounds), (long_periods, rounds)] + ([(rss_periods, 1)] if rss_periods else [])
        for periods, n in lengths:
            on, off = [], []
            load = os.getloadavg()[0]
            for i in range(n):
                w, r, s = _cli_run(periods, f"{tmp}/on", True)
                on.append(w)
                rec = s["recording"]
                w0, r0, _ = _cli_run(periods, f"{tmp}/off", False)
                off.append(w0)
            a, b = float(np.median(on)), float(np.median(off))
            rss[periods] = (r, r0, rec["writer"].get("max_rss_kb"))
            kept = ", ".join(m for m, out in rec["writer"].get("kept_out", {}).items() if not out)
            print(f"cosim run, {periods:5d} periods  {a:7.2f} s with run.rrd, {b:7.2f} s without → recording "
                  f"costs {100 * (a - b) / b:5.1f} % (target ≤ {target.get(periods, 15)} %); "
                  f"{rec['bytes'] / periods / 1e3:.1f} KB per period ({rec['signal_points_per_period']} signal "
                  f"points); run process {rec['run_process_s']:.2f} s in the recorder, writer process "
                  f"{rec['writer']['cpu_s']:.2f} s CPU on the other core{f' (loaded {kept})' if kept else ''}; "
                  f"median of {n} interleaved round{'s' if n > 1 else ''}, load average {load:.1f} before")
        long = rss_periods or long_periods
        (r1, r01, w1), (r2, r02, w2) = rss[101], rss[long]
        print(f"peak RSS of the run process  {r1 / 1024:.0f} MB at 101 periods → {r2 / 1024:.0f} MB at {long} "
              f"({100 * (r2 - r1) / r1:+.0f} %; without recording {r01 / 1024:.0f} → {r02 / 1024:.0f} MB, "
              f"{100 * (r02 - r01) / r01:+.0f} %; target within 20 %); writer process {w1 / 1024:.0f} → {w2 / 1024:.0f} MB "
              f"({100 * (w2 - w1) / w1:+.0f} %)")


def _sweep_rate(engine, tasks) -> tuple[float, float]:
    """Runs per second of ``tasks`` (sweep point tasks) on a started ``engine``, and the mean wall time of
    one run inside its worker (it grows when other processes take the cores)."""
    from cosim.sweep.point import crashed_row, run_point
    t0 = time.perf_counter()
    rows = [r for _, r in engine.map(run_point, tasks, on_error=crashed_row)]
    wall = time.perf_counter() - t0
    bad = [r["message"] for r in rows if r["verdict"] != "ok"]
    if bad:
        raise RuntimeError(f"bench points failed: {bad[:3]}")
    return len(rows) / wall, float(np.mean([r["wall_s"] for r in rows]))


def _task_us(engine, n: int) -> float:
    """Wall µs per task of ``abs`` (nothing to compute) through ``engine.map``: what dispatching one task,
    pickling it and bringing its result back costs, at the engine's full rate."""
    for _ in engine.map(abs, range(n // 10)):                  # warm
        pass
    t0 = time.perf_counter()
    for _ in engine.map(abs, range(n)):
        pass
    return (time.perf_counter() - t0) / n * 1e6


def _cli_sweep(spec: str, out: str, flags: list[str]):
    """``cosim sweep SPEC --out OUT`` as a whole process: wall s, and its table without the columns that differ
    from run to run (sorted by point)."""
    import pandas as pd

    from cosim.sweep.point import VOLATILE
    wall, _ = _timed_cosim(["sweep", spec, "--out", out, "--quiet", *flags])
    df = pd.read_parquet(f"{out}/results.parquet").sort_values("point").reset_index(drop=True)
    return wall, df.drop(columns=[c for c in VOLATILE if c in df.columns])


def bench_sweep(points: int, rounds: int):
    """Sweep throughput: 1 worker against every core on the local pool (warm pools, interleaved rounds), the
    same points on a Dask LocalCluster, each engine's cost per task, and ``cosim sweep`` as a whole process on
    the pool against ``--dask local`` (interleaved).  Targets: ≥ 1.7× on 2 cores; Dask's whole command ≤ 1.2×
    the pool's."""
    import os
    import tempfile

    from cosim.sweep.dask_engine import DaskEngine
    from cosim.sweep.base import local_cores
    from cosim.sweep.pool import ProcessPool
    from cosim.sweep.runner import tasks
    from cosim.sweep.spec import expand, spec_from_dict
    cores = local_cores()
    spec = spec_from_dict({"base": {"set": {"plant.model": "exact"}}, "axes": {"sim.seed": {"range": [1, points]}}})
    pts = expand(spec)
    load = os.getloadavg()[0]
    one, many = ProcessPool(1), ProcessPool(cores)
    t0 = time.perf_counter()
    with DaskEngine(None, cores) as dask:
        dask_start = time.perf_counter() - t0
        with one, many:
            t0 = time.perf_counter()
            for pool in (one, many):                           # start the workers and fill their caches
                _sweep_rate(pool, list(tasks(pts[:2 * pool.workers], pool)))
            start_s = time.perf_counter() - t0
            _sweep_rate(dask, list(tasks(pts[:2 * cores], dask)))
            r1, rn, rd = [], [], []
            for _ in range(rounds):                            # the three interleaved, beside the others' idle workers
                r1.append(_sweep_rate(one, list(tasks(pts, one))))
                rn.append(_sweep_rate(many, list(tasks(pts, many))))
                rd.append(_sweep_rate(dask, list(tasks(pts, dask)))[0])
            pool_us = _task_us(many, 2000)
        item_us = _task_us(dask, 500)                          # the engine's own batches
        batch, dask.batch = getattr(dask, "batch", None), 1    # one item a task: what dispatching one task costs
        dask_us = _task_us(dask, 500)
        dask.batch = batch
    (a, wa), (b, wb) = (tuple(float(np.median(x)) for x in zip(*r)) for r in (r1, rn))
    d = float(np.median(rd))
    print(f"sweep, exact paper points  {a:6.1f} runs/s on 1 worker, {b:6.1f} on {cores} → {b / a:.2f}× (target ≥ 1.7× "
          f"on 2 cores); a run takes {wa * 1e3:.0f} ms in its worker alone, {wb * 1e3:.0f} ms beside {cores - 1} other(s) "
          f"(load average {load:.1f} before); {points} points × {rounds} interleaved rounds, warm pools (starting both "
          f"{start_s:.1f} s)")
    print(f"  the same on Dask         {d:6.1f} runs/s on a LocalCluster of {cores} ({d / b:.2f}× the pool; round by round "
          f"{', '.join(f'{y / x:.2f}×' for (x, _), y in zip(rn, rd))}; starting it {dask_start:.1f} s)")
    print(f"  per task doing nothing   {pool_us:8.0f} µs local pool, {dask_us:8.0f} µs Dask LocalCluster "
          f"({dask_us / pool_us:.0f}×): Dask's dispatch is {100 * dask_us * 1e-6 / (wb / cores):.0f} % of an exact "
          f"paper point's share of the {cores} cores; {item_us:.0f} µs per item in Dask's batches")
    load = os.getloadavg()[0]
    walls: dict[tuple[str, int], list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (points, 1):                                  # one point: what the command costs beside its runs
            with open(f"{tmp}/sweep{n}.toml", "w") as f:
                f.write(f'[base]\nset = {{"plant.model" = "exact"}}\n[axes]\n"sim.seed" = {{range = [1, {n}]}}\n')
        for i in range(rounds):                                # a fresh table each time: every point runs
            for n in (points, 1):
                wp, pool_df = _cli_sweep(f"{tmp}/sweep{n}.toml", f"{tmp}/pool{n}-{i}", [])
                wd, dask_df = _cli_sweep(f"{tmp}/sweep{n}.toml", f"{tmp}/dask{n}-{i}", ["--dask", "local"])
                if not pool_df.equals(dask_df):
                    raise RuntimeError("cosim sweep wrote other rows on Dask than on the local pool")
                walls.setdefault(("pool", n), []).append(wp)
                walls.setdefault(("dask", n), []).append(wd)
    p, q, p1, q1 = (float(np.median(walls[k])) for k in (("pool", points), ("dask", points), ("pool", 1), ("dask", 1)))
    print(f"  cosim sweep, whole process {p:5.2f} s on the local pool of {cores}, {q:5.2f} s with --dask local "
          f"(the cluster's start and stop included) → {q / p:.2f}× (target ≤ 1.2×; round by round "
          f"{', '.join(f'{y / x:.2f}×' for x, y in zip(walls['pool', points], walls['dask', points]))}); the same "
          f"rows; {points} points, median of {rounds} interleaved rounds (load average {load:.1f} before)")
    print(f"  of which one point's sweep {p1:5.2f} s on the pool, {q1:5.2f} s on Dask: the {points - 1} other points "
          f"{p - p1:.2f} s against {q - q1:.2f} s → {(q - q1) / (p - p1):.2f}×")


def _cli_reproduce(out: str, flags: list[str]) -> tuple[float, str]:
    """``cosim reproduce`` as a whole process: wall s, and the report it wrote."""
    wall, _ = _timed_cosim(["reproduce", "--quiet", "--out", out, *flags])
    with open(out) as f:
        return wall, f.read()


def bench_reproduce(rounds: int, quick: bool = False):
    """``cosim reproduce`` on every core (the default) against ``--workers 1``, whole processes, interleaved
    A B A B …; ``quick``: the ``--quick`` report (a smoke test of the bench).  Targets: ≥ 1.7× and ≤ 45 s on 2 cores."""
    import os
    import tempfile

    from cosim.sweep.base import local_cores
    flags = ["--quick"] if quick else []
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        out = f"{tmp}/reproduction.md"             # the same path both times: the report names its --out
        one, many = [], []
        for _ in range(rounds):
            w1, text1 = _cli_reproduce(out, [*flags, "--workers", "1"])
            wn, textn = _cli_reproduce(out, flags)
            if text1 != textn:
                raise RuntimeError("cosim reproduce wrote another report on 1 worker than on every core")
            one.append(w1)
            many.append(wn)
    a, b = float(np.median(one)), float(np.median(many))
    print(f"cosim reproduce{' --quick' if quick else ''}  {b:6.1f} s on {local_cores()} workers (the default), "
          f"{a:6.1f} s on 1 → {a / b:.2f}× (targets ≥ 1.7× and ≤ 45 s on 2 cores); the same report; whole processes, median of "
          f"{rounds} interleaved round(s) (load average {load:.1f} before)")


def _extra_values(theta) -> int:
    """Complex pairs carry two values (Re, Im): the values beyond one per transmitted group."""
    M = (len(theta) - 1) // 2
    return int(np.count_nonzero(theta[M + 1:]))


def bench_certificate(rounds: int):
    """The envelope along the draws and the worst-case margin against the 300-period run they bound."""
    from cosim import resolve, run
    from cosim.studies.stability.l1 import L1LoopBound
    for T in (10, 100):
        cfg = resolve("unstable", overrides={"plant.model": "exact", "channel.enabled": False, "sim.open_loop": False,
                                             "control.start": "cold", "control.iterations": T, "sim.periods": 300})
        run(cfg, keep="scalars")
        times: dict[str, list[float]] = {"run": [], "envelope": [], "margin": []}
        for _ in range(rounds):
            t0 = time.perf_counter()
            run(cfg, keep="scalars")
            t1 = time.perf_counter()
            bound = L1LoopBound(cfg)
            bound.envelope(300)
            t2 = time.perf_counter()
            bound.certify()
            t3 = time.perf_counter()
            times["run"].append(t1 - t0)
            times["envelope"].append(t2 - t1)
            times["margin"].append(t3 - t2)
        run_s, env_s, margin_s = (float(np.median(times[k])) for k in ("run", "envelope", "margin"))
        print(f"ℓ1 certificate, T = {T:3d}    bound + envelope of 300 periods {env_s * 1e3:7.1f} ms, worst-case margin "
              f"{margin_s * 1e3:5.1f} ms → the 300-period run it bounds {run_s * 1e3:.1f} ms "
              f"(envelope {env_s / run_s:.1f}× the run); median of {rounds}")


def bench_fleet(loops: int, rounds: int):
    """A fleet on a shared medium against its loops one after another, alone (interleaved rounds)."""
    from cosim import fleet
    from cosim.loop import run
    spec = fleet.parse({"medium": {"kind": "shared_fifo", "rate_bps": 1e6},
                        "loop": [{"set": {"plant.model": "exact", "sim.seed": s, "sim.periods": 100,
                                          "sim.open_loop": False}} for s in range(loops)]}, "bench")
    # the baseline: each loop on private links of the same rate, so both sides switch θ̂ after a delay
    private = [lp.config.replace(**{"channel.rate_bps": 1e6, "channel.state_rate_bps": 1e6}) for lp in spec.loops]
    run(private[0], keep="scalars")                                # the shared period maps built once
    times: dict[str, list[float]] = {"fleet": [], "alone": []}
    for _ in range(rounds):
        t0 = time.perf_counter()
        fr = fleet.run(spec, alone=False)
        t1 = time.perf_counter()
        for cfg in private:
            run(cfg, keep="scalars")
        t2 = time.perf_counter()
        times["fleet"].append(t1 - t0)
        times["alone"].append(t2 - t1)
    f, a = (float(np.median(times[k])) for k in ("fleet", "alone"))
    print(f"fleet, {loops} loops × 100 periods  shared_fifo {f:6.2f} s (utilisation {fr.utilisation():.1%}) → one "
          f"after another on private 1 Mbit/s links {a:6.2f} s: {f / a:.2f}× (target ≤ 1.5×); median of {rounds}")


def bench_ppc(repeats: int):
    """A plan per period, C kernel against numpy (the same problem), and against a one-period θ[k]."""
    from cosim.assemble import build_plant_model, control_settings, reference_function
    from cosim.config import resolve
    from cosim.control import fista as numpy_fista
    from cosim.control.controller import Controller
    from cosim.loop import run
    from cosim.model.lti import PeriodModel
    cfg = resolve("paper", overrides={"plant.model": "exact", "control.horizon": 4, "control.iterations": 50})
    states = run(cfg, keep="scalars").x
    plant, _, dac = build_plant_model(cfg)

    def controller(c):
        return Controller(PeriodModel(plant, dac), control_settings(c), reference_function(c), seed=0)
    times = {}
    for name, c, solve in (("C kernel", cfg, None), ("numpy", cfg, numpy_fista.fista),
                           ("θ[k], H = 1", cfg.replace(**{"control.horizon": 1}), None)):
        ctrl = controller(c)
        if solve is not None:
            ctrl.ppc.solve = solve
        samples = []
        for _ in range(max(1, repeats // len(states))):
            for k, x in enumerate(states):
                samples.append(median_us(lambda: ctrl.plan(k, x), 1))
        times[name] = float(np.median(samples))
    c, n, one = times["C kernel"], times["numpy"], times["θ[k], H = 1"]
    print(f"plan per period, H = 4     {c:8.1f} µs median (C kernel, blocks of groups) → numpy {n:.1f} µs: "
          f"{n / c:.1f}× faster; one period's θ[k] at the same iterations {one:.1f} µs ({c / one:.1f}× for the plan)")


def bench_startup(rounds: int):
    """``cosim --help`` and ``cosim keys --help`` against bare Python, whole processes, interleaved A B C A B C …
    after one warm-up round (byte code, page cache).  Target: ≤ 0.2 s each."""
    import subprocess
    import sys
    from pathlib import Path
    script = Path(sys.executable).with_name("cosim")          # the console script beside this interpreter
    cosim = [str(script)] if script.exists() else [sys.executable, "-m", "cosim"]
    commands = {"bare": [sys.executable, "-c", "pass"], "help": [*cosim, "--help"], "keys": [*cosim, "keys", "--help"]}
    walls = {name: [] for name in commands}
    for i in range(rounds + 1):
        for name, argv in commands.items():
            t0 = time.perf_counter()
            subprocess.run(argv, stdout=subprocess.DEVNULL, check=True)
            if i:
                walls[name].append(time.perf_counter() - t0)
    bare, help_, keys = (float(np.median(walls[name])) for name in commands)
    print(f"start-up, cosim --help     {help_ * 1e3:6.0f} ms, cosim keys --help {keys * 1e3:.0f} ms (target ≤ 200 ms) "
          f"against python -c pass {bare * 1e3:.0f} ms → {help_ / bare:.1f}× and {keys / bare:.1f}× bare Python; whole "
          f"processes, median of {rounds} interleaved rounds")


def machine() -> str:
    """The CPU, its cores, the OS and the versions the figures were measured with."""
    import os
    import platform
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return (f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; Python "
            f"{platform.python_version()}, numpy {np.__version__}")


class _Tee:
    """stdout, and a copy of every line for the figures file."""

    def __init__(self, out):
        self.out, self.lines = out, []

    def write(self, text: str) -> int:
        self.lines.append(text)
        return self.out.write(text)

    def flush(self) -> None:
        self.out.flush()


def write_figures(path: str, text: str, started: float) -> None:
    """``path``: the figures of a full run as printed, headed by the machine and the date they were measured on."""
    import datetime
    head = (f"# Benchmarks\n\nWritten by `python tools/bench.py` (a full run, {(time.time() - started) / 60:.0f} min) on "
            f"{datetime.date.today().isoformat()}, on {machine()}. Every figure stands beside a baseline measured in "
            "the same run (interleaved rounds); each line states its target. Timings move with the machine and its "
            "load; the ratios move less.\n\n")
    with open(path, "w") as f:
        f.write(head + "```\n" + text.rstrip("\n") + "\n```\n")


def main():
    import sys
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer repeats (smoke test); writes no figures file")
    ap.add_argument("--out", default="docs/bench.md",
                    help="where a full run writes its figures (default: docs/bench.md, which README links)")
    args = ap.parse_args()
    started = time.time()
    tee = sys.stdout = _Tee(sys.stdout)
    try:
        run_all(args.quick)
    finally:
        sys.stdout = tee.out
    if not args.quick:
        write_figures(args.out, "".join(tee.lines), started)
        print(f"figures written to {args.out}")


def run_all(quick: bool) -> None:
    repeats = 200 if quick else 2000
    bench_controller(repeats)
    bench_exact_setup(2 if quick else 5)
    bench_loop(10 if quick else 101)
    bench_period_cost(60 if quick else 400, 1 if quick else 3)
    bench_me(2 if quick else 10)
    bench_me_against_cs(1 if quick else 2, 1 if quick else 3)
    bench_codec(50 if quick else 500)
    bench_receive(50 if quick else 500)
    bench_open_loop(2 if quick else 5, 200 if quick else 2000)
    bench_recording(2 if quick else 5, 2000, 1000 if quick else 10_000)
    bench_sweep(20 if quick else 60, 2 if quick else 3)
    bench_reproduce(1 if quick else 3, quick=quick)
    bench_certificate(2 if quick else 5)
    bench_fleet(20 if quick else 100, 1 if quick else 3)
    bench_ppc(100 if quick else 600)
    bench_startup(5 if quick else 21)


if __name__ == "__main__":
    main()
