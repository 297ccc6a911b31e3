"""Model Exchange with events: the project's master loop against two references on a third-party FMU.

``Limited`` (``exported_fmus``, exported by PythonFMU3) has an input limiter, an output limiter and a
time event; in Model Exchange all three act only through the FMU's event update.  References:

* the same FMU's Co-Simulation, which applies the limits inside every RK4 stage (h = 1e-4) and so
  needs no event handling at all: they agree to the CS integration error (measured 2.5e-5 at the
  time event, where RK4's stage times straddle t_on; a master that ignores events is off by 0.28);
* fmpy's own ``simulate_fmu`` (CVODE, its event loop) with the same piecewise-constant input: 5e-9.
"""
import numpy as np
import pytest

from cosim.model.basis import Basis, sample_times
from cosim.model.dac import Dac
from cosim.plant.fmu import FmuPlant
from cosim.plant.identify import identify
from cosim.plant.interface import DacOutput

from .exported_fmus import build_limited

T, M, L = 1.0, 2, 40
LIMITS = {"ulim": 0.8, "ylim": 0.05, "t_on": 1.37, "w_on": 3.0}
THETA = np.array([1.0, 1.5, -0.7, 0.3, 0.2])     # real coordinates: u(t) reaches ±2.7, y_raw ±0.1
PERIODS = 3


@pytest.fixture(scope="module")
def limited(tmp_path_factory):
    pytest.importorskip("pythonfmu3")
    return build_limited(tmp_path_factory.mktemp("limited"))


def _run(fmu, interface, params, periods=PERIODS, kind="zoh", solver="bdf"):
    dac = Dac(Basis(T, M, "real"), kind, L)
    plant = FmuPlant(fmu, dac, interface=interface, parameters=params, solver=solver)
    try:
        ys = [plant.advance(k, DacOutput.of(dac, THETA)).y for k in range(periods)]
        return np.concatenate(ys), plant.state(), dict(plant.me.events) if interface == "me" else None
    finally:
        plant.close()


@pytest.mark.parametrize("solver", ["bdf", "adams"])
def test_me_locates_state_input_and_time_events(limited, solver):
    y_me, x_me, events = _run(limited, "me", LIMITS, solver=solver)
    y_cs, x_cs, _ = _run(limited, "cs", LIMITS)
    assert np.max(np.abs(y_cs)) == pytest.approx(LIMITS["ylim"])          # the output limit is reached
    assert events["state"] >= 4 and events["input"] >= 4 and events["time"] == 1, events
    assert np.max(np.abs(y_me - y_cs)) < 2e-4
    assert np.max(np.abs(x_me - x_cs)) < 1e-6
    y_free, _, _ = _run(limited, "me", {"t_on": 1e9})           # no limits: the linear plant
    assert np.max(np.abs(y_free - y_cs)) > 0.05                # what ignoring the events would give


def test_me_matches_fmpy_simulate_fmu(limited):
    """fmpy's ME simulation with the ZOH DAC's input as a step signal (repeated times = jumps)."""
    from fmpy import simulate_fmu
    dac = Dac(Basis(T, M, "real"), "zoh", L)
    values = DacOutput.of(dac, THETA).values
    tau = dac.step
    times, us = [], []
    for k in range(PERIODS):
        for i, v in enumerate(values):
            t_a, t_b = (k * L + i) * tau, (k * L + i + 1) * tau
            times += [t_a, t_b]
            us += [v, v]
    signal = np.array(list(zip(times, us)), dtype=[("time", float), ("u", float)])
    ref = simulate_fmu(str(limited), fmi_type="ModelExchange", start_time=0.0, stop_time=PERIODS * T,
                       input=signal, output=["y"], output_interval=tau, relative_tolerance=1e-10,
                       start_values=LIMITS, record_events=False)
    y_me, _, _ = _run(limited, "me", LIMITS)
    ours = np.concatenate([y_me[k * (L + 1): k * (L + 1) + L] for k in range(PERIODS)] + [y_me[-1:]])
    theirs = np.interp(np.arange(PERIODS * L + 1) * tau, ref["time"], ref["y"])
    assert np.max(np.abs(ours - theirs)) < 1e-7       # measured 5e-9: both CVODE at rtol 1e-10


def test_me_identification_sees_the_limits_like_cs(limited):
    """The limiter engages inside the probe amplitude: both interfaces must call the plant nonlinear."""
    verdicts = {}
    for interface in ("me", "cs"):
        dac = Dac(Basis(T, M, "complex"), "zoh", L)
        plant = FmuPlant(limited, dac, interface=interface, parameters={"ulim": 0.3})
        try:
            model = identify(plant, dac, sample_times(T, 2 * M + 1, "open"), warn=False)
        finally:
            plant.close()
        verdicts[interface] = model.report
    assert not verdicts["me"]["linear"] and not verdicts["cs"]["linear"]
    # the likely cause is named: the mode switches the ME master saw (CS hides its events)
    assert verdicts["me"]["events"] > 0 and "switched modes at" in verdicts["me"]["warning"]
    assert "nonlinear in amplitude" in verdicts["cs"]["warning"]      # the saturation: 3θ is not 3× θ


@pytest.mark.parametrize("t_on, time_events", [(1.0, 1), (0.25, 1), (0.0, 0)])
def test_time_events_on_a_period_boundary_a_knot_and_at_the_start(limited, t_on, time_events):
    """t_on at the end of period 0 (T = 1), at knot 10 (τ = 1/40), and at t = 0 (the initial event
    iteration switches w on, no time event is left)."""
    params = {**LIMITS, "t_on": t_on}
    y_me, x_me, events = _run(limited, "me", params)
    y_cs, x_cs, _ = _run(limited, "cs", params)
    assert events["time"] == time_events, events
    assert np.max(np.abs(y_me - y_cs)) < 2e-4 and np.max(np.abs(x_me - x_cs)) < 1e-6


def test_a_mode_set_by_the_probes_state_is_iterated_before_y_is_read(limited):
    """Model Exchange: states set by the master (a probe's initial state) put the output limiter in its
    active mode; the FMI event iteration after the set must run before y is read, so y is the limit, as the
    model says — not the raw −5 x1 + x2 with the mode of the state before (before: `restart` refreshed the
    indicator signs after the set, so the iteration was skipped)."""
    dac = Dac(Basis(T, M, "real"), "zoh", L)
    plant = FmuPlant(limited, dac, interface="me", parameters={"ylim": 0.05})
    try:
        plant.reset(initial_state=np.array([-1.0, 0.0]))          # raw y = 5: far above the limit
        y = plant.advance(0, DacOutput.of(dac, np.zeros(dac.basis.n_coeffs))).y
        assert y[0] == pytest.approx(0.05, abs=1e-12)
        assert np.all(np.abs(y) <= 0.05 + 1e-9)                   # the limit holds while raw y is above it
        plant.reset()                                             # back to x = 0: the mode follows again
        y = plant.advance(0, DacOutput.of(dac, np.zeros(dac.basis.n_coeffs))).y
        assert np.max(np.abs(y)) < 1e-12
    finally:
        plant.close()
