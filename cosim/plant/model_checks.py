"""Is the model identified from an FMU fit to control with?  Checks made before the run, each with the likely
cause and the fix to try.

The identified period model (``cosim.plant.identify``) is what the controller believes:
y = G θ + H x, x[k+1] = A_T x + Γ_T θ.  It can be wrong in ways the FMU does not report:

* **not finite, or the output does not move** — G has NaN/inf, or G ≡ 0 (``plant.output`` does not
  respond to ``plant.input`` within a period): running is meaningless → stop;
* **the exporter's solver**: a Co-Simulation FMU integrates with its own solver at the communication
  step τ; a fixed-step explicit solver at too large a τ diverges or is inaccurate.  The same probe is run
  again at τ/``REFINE`` and the end states compared (``step_dependence``): the model of a well-resolved
  FMU does not depend on τ.  Above ``STEP_STOP`` with an unstable ρ(A_T), or far above it, the
  model is the solver's artefact → stop; above ``STEP_WARN`` → warn;
* **an unstable period map** ρ(A_T) > 1 that the refined probe confirms: the plant itself is unstable
  and the controller must stabilise it → warn;
* **an affine offset** and **nonlinearity**: warnings (the run goes on with the linearisation), each
  naming the likely cause: mode switches at events, the exporter's solver, or ``plant.states`` that
  miss part of the state.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: the refined probe runs at τ / REFINE
REFINE = 10
#: relative change of the probe's end state at τ/REFINE above which the model depends on the step
STEP_WARN, STEP_STOP = 1e-3, 0.1
#: ρ(A_T) above which the period map is unstable: an undamped oscillator identified to 1e-9 has ρ = 1 + 1e-9
UNSTABLE = 1.0 + 1e-6


@dataclass(frozen=True)
class Finding:
    """One result of the checks: ``stop`` (running would be meaningless) or ``warn``."""
    severity: str
    text: str


def finite_and_responsive(name: str, G: np.ndarray, H: np.ndarray, A_T: np.ndarray, input_name: str,
                          output_name: str) -> list[Finding]:
    bad = [m for m, v in (("G", G), ("H", H), ("A_T", A_T)) if v.size and not np.all(np.isfinite(v))]
    if bad:
        return [Finding("stop", f"the model identified from {name!r} is not finite ({', '.join(bad)} hold NaN or "
                                "inf): the FMU's response to a probe blew up. Try plant.interface = 'me', more "
                                "sim.steps_per_period, or plant.parameters that make the model well-posed")]
    if not np.any(G):
        return [Finding("stop", f"{output_name!r} of {name!r} does not respond to {input_name!r} within a period "
                                "(G = 0): nothing can be controlled. Choose plant.input and plant.output so the "
                                "output depends on the input (cosim probe lists them)")]
    return []


def step_findings(name: str, dependence: float, rho: float, rho_refined: float | None, L: int,
                  has_me: bool) -> list[Finding]:
    """The Co-Simulation step check: the probe at τ = T/L against τ/REFINE."""
    fix = (f"raise sim.steps_per_period (e.g. to {REFINE * L})" + (" or use plant.interface = 'me' (the FMU "
           "offers Model Exchange, integrated here with error control)" if has_me else ""))
    where = (f"one probe period's end state changes by {dependence:.3g} (relative) between τ = T/{L} and "
             f"T/{REFINE * L}; |eig(A_T)| max {rho:.4g} at T/{L}"
             + (f", {rho_refined:.4g} at T/{REFINE * L}" if rho_refined is not None else ""))
    if dependence > STEP_STOP and (rho > UNSTABLE or dependence > 1e3 * STEP_STOP):
        return [Finding("stop", f"the Co-Simulation solver exported in {name!r} does not converge at the "
                                f"communication step: {where}. The identified model is the solver's artefact; "
                                f"{fix}")]
    out = []
    if dependence > STEP_WARN:
        out.append(Finding("warn", f"the Co-Simulation result of {name!r} depends on the communication step: {where}; "
                                   f"the controller's model carries that error. For a sharper model, {fix}"))
    if rho > UNSTABLE:
        out.append(Finding("warn", f"the identified period map of {name!r} is unstable (|eig(A_T)| max {rho:.6g}): "
                                   "left alone the plant's state grows each period, and the loop must stabilise it"))
    return out


def nonlinearity_causes(events: int, dependence: float | None, states_given: bool, states: list[str]) -> list[str]:
    """The likely causes of a failed linearity check, most likely first, each with the fix to try."""
    causes = []
    if events:
        causes.append(f"the FMU switched modes at {events} events during the probes (limits, saturations, "
                      "dead zones or hysteresis): the model is nonlinear, and the loop runs on its "
                      "linearisation — keep the command within the linear range")
    if dependence is not None and dependence > STEP_WARN:
        causes.append(f"the exported Co-Simulation solver's error (its result changes by {dependence:.2g} with "
                      f"{REFINE}× more steps): raise sim.steps_per_period or use plant.interface = 'me'")
    if states_given:
        causes.append(f"plant.states = {states} may miss part of the state: then the response depends on memory "
                      "the sensor does not read; name every state variable (positions, velocities, "
                      "integrator outputs)")
    if not causes:
        causes.append("the model itself is nonlinear (no events, step dependence or hidden state found): the "
                      "loop runs on the linearisation identified at the probe amplitude")
    return causes
