"""Each diagnosis of the identification names the cause the FMU was built to have (issue 28, item 8): PythonFMU3
exports of ``tests.plant.exported_fmus.build_ode`` with exactly one defect each, probed through ``prepare`` as
``cosim run`` does, on a small basis (M = 10) so the probes are quick."""
from __future__ import annotations

import warnings

import pytest

from cosim.config import resolve
from cosim.loop import prepare
from cosim.plant.errors import UnfitModelError
from cosim.plant.model_checks import STEP_WARN, steps_needed

from .exported_fmus import build_linear, build_ode

pytest.importorskip("pythonfmu3")

SMALL = {"basis.harmonics": 10, "control.samples": 11, "basis.grid": "closed", "dac.kind": "zoh",
         "sim.periods": 1, "sim.open_loop": False}


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("diagnoses")
    return {
        "loud": build_linear("TwoMass", d, gain=1e300, model_name="LoudTwoMass"),
        "pendulum": build_ode("SinPendulum", ["th", "om"],
                              "return [x[1], -9.81 * math.sin(x[0]) - 0.5 * x[1] + u]", "x[0]", d),
        "hidden": build_ode("ThirdStateHidden", ["a", "b", "c"],
                            "return [x[1], -4.0 * x[0] - 2.0 * x[1] + x[2], -3.0 * x[2] + u]", "x[0]", d),
        "euler": build_ode("EulerMassDamper", ["s", "v"], "return [x[1], -100.0 * x[0] - 10.0 * x[1] + u]",
                           "x[0]", d, cs="euler"),
    }


def _identify(fmu, **overrides):
    """The identification's report and the texts of the warnings it gave."""
    cfg = resolve("paper", overrides={**SMALL, "plant.fmu": str(fmu), **overrides})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        setup = prepare(cfg)
    setup.plant.close()
    return setup.model.report, [str(w.message) for w in caught]


def test_an_output_out_of_double_range_is_named_as_the_output_gain_not_the_solver(fmus):
    """y = 1e300·x₂ with moderate states: the output equation's gain, not the exporter's solver (the step check
    used to divide two overflowed norms and call the solver non-convergent)."""
    with pytest.raises(UnfitModelError) as err:
        _identify(fmus["loud"], **{"sim.steps_per_period": 200})
    text = str(err.value)
    assert "output equation's gain" in text and "out of double precision's range" in text
    assert "does not converge" not in text and "Co-Simulation solver" not in text and "steps_per_period" not in text


def test_a_sin_nonlinearity_with_complete_states_is_not_blamed_on_plant_states(fmus):
    report, said = _identify(fmus["pendulum"], **{"plant.states": ["th", "om"], "plant.interface": "me",
                                                  "sim.steps_per_period": 200})
    assert not report["linear"] and report["memory"] < 1e-6          # the memory check: the states are complete
    warning = next(w for w in said if "is not linear" in w)
    assert "nonlinear in amplitude" in warning and "may miss part of the state" not in warning
    assert "the named states are complete" in warning


def test_a_state_the_sensor_does_not_read_is_found_by_the_memory_check(fmus):
    """A linear model with a third state that plant.states leaves out: linear in every probe from reset (so the
    linearity checks pass), found only by restarting from a reached state."""
    report, said = _identify(fmus["hidden"], **{"plant.states": ["a", "b"], "plant.interface": "me",
                                                "sim.steps_per_period": 200})
    assert report["linear"] and report["memory"] > 1e-4
    assert any("plant.states = ['a', 'b'] of 'ThirdStateHidden' miss part of the state" in w for w in said), said
    complete, said = _identify(fmus["hidden"], **{"plant.states": ["a", "b", "c"], "plant.interface": "me",
                                                  "sim.steps_per_period": 200})
    assert complete["memory"] < 1e-6 and not any("miss part of the state" in w for w in said)


def test_the_suggested_steps_clear_the_step_check(fmus):
    """A one-Euler-step-per-doStep export: the step check's suggestion is measured from the solver's order, and
    following it clears the check (10× more steps, the old suggestion, still warned and asked for 10× again)."""
    report, said = _identify(fmus["euler"], **{"sim.steps_per_period": 200})
    assert report["step_dependence"] > 10 * STEP_WARN           # 10× the steps would not clear it (order 1)
    text = next(w for w in said if "depends on the communication step" in w)
    needed = int(text.split("raise sim.steps_per_period to ")[1].split()[0])
    assert needed % 200 == 0 and 2000 < needed <= 20_000
    after, said = _identify(fmus["euler"], **{"sim.steps_per_period": needed})
    assert after["step_dependence"] < STEP_WARN and not any("communication step" in w for w in said)


@pytest.mark.parametrize("p", [1.0, 2.0, 4.0])
def test_steps_needed_inverts_a_power_law(p):
    """Changes of a probe under an error C τ^p: the suggested L′ brings C (T/L′)^p to at most the target / 2."""
    L, target = 100, 1e-3
    C = 0.05 * L ** p                                    # an error of 5 % at τ = T/L
    error = lambda steps: C * (1.0 / steps) ** p          # noqa: E731
    d1, d2 = abs(error(L) - error(10 * L)), abs(error(2 * L) - error(10 * L))
    needed = steps_needed(L, d1, d2, target)
    assert needed % L == 0 and error(needed) <= target / 2 * (1 + 1e-9)
    assert error(needed - L) > target / 2                        # the smallest multiple of L that does it
    assert steps_needed(L, 1e-3, 2e-3, target) is None           # halving τ changed more: not C τ^p, no suggestion
