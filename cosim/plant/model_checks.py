"""Is the model identified from an FMU fit to control with?  Checks made before the run, each with the likely
cause and the fix to try.

The identified period model (``cosim.plant.identify``) is what the controller believes:
y = G θ + H x, x[k+1] = A_T x + Γ_T θ.  It can be wrong in ways the FMU does not report:

* **not finite, or the output does not move** — G has NaN/inf, or G ≡ 0 (``plant.output`` does not
  respond to ``plant.input`` within a period): running is meaningless → stop;
* **out of range** — the output's response to a unit probe beyond ``HUGE`` (or its states', if they are
  moderate, the output equation's gain): the controller's products (‖G‖², Gᵀ G) leave double precision
  (1.8e308) → stop, naming which of the two is out of scale;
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

import math
from dataclasses import dataclass

import numpy as np

#: the refined probe runs at τ / REFINE
REFINE = 10
#: relative change of the probe's end state at τ/REFINE above which the model depends on the step
STEP_WARN, STEP_STOP = 1e-3, 0.1
#: |response| to a unit probe above which the controller's squares and products overflow double precision
#: (‖G‖² sums L·N squares: 1e100² · 1e6 stays far below 1.8e308)
HUGE = 1e100
#: ρ(A_T) above which the period map is unstable: an undamped oscillator identified to 1e-9 has ρ = 1 + 1e-9
UNSTABLE = 1.0 + 1e-6


@dataclass(frozen=True)
class Finding:
    """One result of the checks: ``stop`` (running would be meaningless) or ``warn``."""
    severity: str
    text: str


def finite_and_responsive(name: str, G: np.ndarray, H: np.ndarray, A_T: np.ndarray, input_name: str,
                          output_name: str, Gamma_T: np.ndarray | None = None) -> list[Finding]:
    """Stops for a model that is not finite, out of double precision's range, or does not respond.  ``Gamma_T``:
    the states' response to the same probes, to tell an output equation's gain from exploding states."""
    with np.errstate(all="ignore"):
        x_scale = float(np.max(np.abs(Gamma_T))) if Gamma_T is not None and Gamma_T.size else None
    y_scale = float(np.max(np.abs(G))) if G.size and np.all(np.isfinite(G)) else None
    states_fine = x_scale is not None and np.isfinite(x_scale) and x_scale <= HUGE
    if y_scale is not None and y_scale > HUGE or (y_scale is None and states_fine and not np.all(np.isfinite(G))):
        reach = f"|{output_name}| = {y_scale:.3g}" if y_scale is not None else f"{output_name!r} reaches inf"
        if states_fine:
            return [Finding("stop", f"the output {output_name!r} of {name!r} is out of double precision's range: a "
                                    f"unit probe of {input_name!r} gives {reach}, while the states move by at most "
                                    f"{x_scale:.3g} — the output equation's gain is the cause, not the states or a "
                                    f"solver. The controller's ‖G‖² would overflow (above {HUGE:g} per unit input "
                                    "it cannot work). Scale the output (a plant.parameters gain, or its unit) so a "
                                    "unit input moves it by a moderate amount")]
        return [Finding("stop", f"the response of {name!r} to a unit probe is out of double precision's range "
                                f"({reach}, the states by {x_scale:.3g}): the model explodes within a period. Check "
                                "plant.parameters (units, signs) and the model's free response (cosim probe)")]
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


def steps_needed(L: int, change_1: float, change_2: float, target: float) -> int | None:
    """The steps per period at which the exporter's solver changes a probe by about ``target / 2``, measured:
    the probe at τ = T/L, τ/2 and τ/REFINE, an error e(τ) ≈ C τ^p, changes d₁ = |y(τ) − y(τ/10)| ≈ e(τ)(1 − 10^-p)
    and d₂ = |y(τ/2) − y(τ/10)| ≈ e(τ)(2^-p − 10^-p); their ratio gives the order p (bisection on [0.25, 8]),
    then e(τ) and the L′ with e(T/L′) = target/2.  Rounded up to a whole multiple of L (so every grid condition L
    met, L′ meets).  None when the two changes do not fit C τ^p (not in the asymptotic range)."""
    if not (np.isfinite(change_1) and np.isfinite(change_2)) or change_2 <= 0 or change_1 <= change_2:
        return None
    ratio = change_1 / change_2

    def r(p: float) -> float:
        return (1 - 10.0 ** -p) / (2.0 ** -p - 10.0 ** -p)
    lo, hi = 0.25, 8.0
    if not r(lo) <= ratio <= r(hi):
        return None
    for _ in range(60):          # r grows with p
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if r(mid) < ratio else (lo, mid)
    p = (lo + hi) / 2
    error = change_1 / (1 - 10.0 ** -p)
    factor = max(1.0, (error / (target / 2)) ** (1 / p))
    return int(L * math.ceil(factor - 1e-9))


def step_findings(name: str, dependence: float, rho: float, rho_refined: float | None, L: int,
                  has_me: bool, needed: int | None = None) -> list[Finding]:
    """The Co-Simulation step check: the probe at τ = T/L against τ/REFINE; ``needed``: ``steps_needed``."""
    more = (f"raise sim.steps_per_period to {needed} (measured: the solver's error falls below the check's "
            f"{STEP_WARN:g} there)" if needed else f"raise sim.steps_per_period (e.g. to {REFINE * L})")
    fix = more + (" or use plant.interface = 'me' (the FMU offers Model Exchange, integrated here with error "
                  "control)" if has_me else "")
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


def hidden_state_text(name: str, memory: float, states: list[str], given: bool) -> str:
    """The memory check failed: set to the state a history reached, the FMU's free response is not that
    history's continuation — the named states do not determine the future."""
    which = f"plant.states = {states}" if given else f"the states {states} the sensor reads"
    return (f"{which} of {name!r} miss part of the state: set to the state a probe period reached, the FMU's free "
            f"response differs from that period's own continuation by {memory:.2g} (relative), so the output "
            "depends on memory the sensor does not read; name every state variable (positions, velocities, "
            "integrator outputs, filter states) in plant.states")


def nonlinearity_causes(events: int, dependence: float | None, states_given: bool, states: list[str],
                        scaling: float | None = None, memory: float | None = None,
                        tolerance: float = 1e-6) -> list[str]:
    """The likely causes of a failed linearity check, most likely first, each with the fix to try — each named
    only on its evidence: events counted, the step check, the memory check (``memory``: None where states
    cannot be set), the scaling residual (3θ against θ from the same state: exact for a linear model,
    whatever states it hides)."""
    causes = []
    if events:
        causes.append(f"the FMU switched modes at {events} events during the probes (limits, saturations, "
                      "dead zones or hysteresis): the model is nonlinear, and the loop runs on its "
                      "linearisation — keep the command within the linear range")
    if dependence is not None and dependence > STEP_WARN:
        causes.append(f"the exported Co-Simulation solver's error (its result changes by {dependence:.2g} with "
                      f"{REFINE}× more steps): raise sim.steps_per_period or use plant.interface = 'me'")
    if memory is not None and memory > tolerance:
        causes.append(f"plant.states = {states} miss part of the state (the memory check differs by {memory:.2g}): "
                      "name every state variable")
    elif memory is None and states_given and (scaling is None or scaling <= tolerance):
        causes.append(f"plant.states = {states} may miss part of the state: then the response depends on memory "
                      "the sensor does not read; name every state variable (positions, velocities, "
                      "integrator outputs)")
    if scaling is not None and scaling > tolerance and not events:
        complete = " (the named states are complete: the memory check agrees)" if memory is not None else ""
        causes.append(f"the model's equations are nonlinear in amplitude: the response to 3θ is not 3× the "
                      f"response to θ (scaling residual {scaling:.2g}){complete} — a sin, a product, a "
                      "smooth saturation; the loop runs on the linearisation at the probe amplitude, so keep "
                      "the command and the state small, or give a linear model")
    if not causes:
        causes.append("the model itself is nonlinear (no events, step dependence or hidden state found): the "
                      "loop runs on the linearisation identified at the probe amplitude")
    return causes
