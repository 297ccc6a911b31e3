"""The controller's model from the FMU itself: G, H (and A_T, Γ_T) identified by probing.

For a plant that is linear over one period (paper eq. for y_k):

    y(t) = H(t) x[k] + G(t) θ[k],      x[k+1] = A_T x[k] + Γ_T θ[k].

The FMU is driven through the same DAC path the loop uses (``FmuPlant.advance`` with a
``DacOutput``), in the real cos/sin coordinates, and every response is taken as a difference to a
baseline run, so a nonzero initial state or an affine offset does not enter G or H:

* G, Γ_T: column m = (response to θ = a·e_m) − (response to θ = 0), divided by a, from zero state
  (or, if the state cannot be set, from the FMU's own initial state: linearity makes it the same).
* H, A_T: free responses from unit initial states s·e_i, minus the free response from x = 0.  The
  state is set through the Model Exchange states or through start values before initialisation;
  an FMU that offers neither is probed by *reached* states: the G probes run one more period with
  θ = 0, and H = ΔY₂ ΔX₁⁺, A_T = ΔX₂ ΔX₁⁺ over the states ΔX₁ = Γ_T reached from zero (needs a
  controllable plant).

Quality (``IdentifiedModel.report``): relative residuals of superposition (a random θ and x against
G θ + H x) and scaling (the response to 3θ against three times the response to θ), the affine offset
(output from x = 0, θ = 0), and — when (A, b, c, d) are known — the relative error of G and H
against the closed form of ``lti.PeriodModel``.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from ..model.basis import Basis
from ..model.dac import Dac
from .description import STATES_OPTIONS
from .errors import FmuError, FmuSetupError
from .fmu import FmuPlant
from .interface import DacOutput
from .model_checks import (REFINE, STEP_WARN, UNSTABLE, Finding, finite_and_responsive, hidden_state_text,
                           nonlinearity_causes, step_findings, steps_needed)
from ..model.lti import PeriodModel, StateSpace

#: relative superposition/scaling residual above which the plant counts as nonlinear
LINEARITY_TOLERANCE = 1e-6


class PlantModelWarning(UserWarning):
    """A finding of the checks on the identified model (``cosim.plant.model_checks``) that does not stop the run."""


class NonlinearPlantWarning(PlantModelWarning):
    """The FMU failed the linearity checks (or is affine): the loop runs on the identified linearisation."""


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """‖a − b‖ / ‖b‖ (‖a − b‖ if b = 0), scaled first so values near the edge of double range do not overflow."""
    with np.errstate(all="ignore"):
        scale = float(np.max(np.abs(b))) if np.size(b) else 0.0
        if not np.isfinite(scale):
            return float("nan")
        scale = scale if scale > 0 else 1.0
        d, nb = np.linalg.norm((a - b) / scale), np.linalg.norm(b / scale)
    return float(d / nb) if nb > 0 else float(d * scale)


class IdentifiedModel:
    """G, H, A_T, Γ_T identified from an FMU; stands in for ``lti.PeriodModel`` in ``Controller``.

    ``G(times)`` and ``H(times)`` answer for the times that were identified (the communication
    grid iτ and the ``times`` given to ``identify``), always in real cos/sin coordinates.
    """

    plant = None

    def __init__(self, dac: Dac, times: np.ndarray, G: np.ndarray, H: np.ndarray, A_T: np.ndarray,
                 Gamma_T: np.ndarray, report: dict[str, Any]):
        self.dac = dac
        self.basis: Basis = dac.basis
        self.times = np.asarray(times, dtype=float)
        self._G, self._H = G, H
        self.A_T, self.Gamma_T = A_T, Gamma_T
        self.report = report

    @property
    def feedthrough(self) -> float:
        """d̂ = y(0⁺)/u(0⁺) from zero state under the constant probe θ = e₀ (u = 1/√T): G's row at t = 0,
        column 0, times √T — exact for a linear plant (``cosim.model.metrics.PeriodError``)."""
        return float(self.G(np.zeros(1))[0, 0] * np.sqrt(self.basis.period))

    def real_coordinates(self) -> "IdentifiedModel":
        """The model in real cos/sin coordinates (already so)."""
        return self

    def _rows(self, times: np.ndarray) -> np.ndarray:
        times = np.atleast_1d(np.asarray(times, dtype=float))
        idx = np.searchsorted(self.times, times)
        idx = np.clip(idx, 0, len(self.times) - 1)
        left = np.clip(idx - 1, 0, len(self.times) - 1)
        pick = np.where(np.abs(self.times[left] - times) < np.abs(self.times[idx] - times), left, idx)
        scale = max(self.basis.period, 1.0)
        miss = np.abs(self.times[pick] - times) > 1e-9 * scale
        if np.any(miss):
            raise ValueError(f"times {times[miss][:5]} were not identified (identified: the communication "
                             "grid and the controller's sample grid); pass them to identify(times=...)")
        return pick

    def G(self, times: np.ndarray) -> np.ndarray:
        return self._G[self._rows(times)]

    def H(self, times: np.ndarray) -> np.ndarray:
        return self._H[self._rows(times)]

    def summary_lines(self) -> list[str]:
        r = self.report
        out = [f"identified   G {self._G.shape[1]} basis responses, H {self._H.shape[1]} free responses "
               f"({r['state_method']}), {r['probes']} probe periods",
               f"linearity    superposition residual {r['superposition']:.2e}, scaling residual "
               f"{r['scaling']:.2e} (relative; probe amplitude {r['amplitude']:g})"
               + ("" if r["linear"] else "  → NONLINEAR"),
               f"offset       max |y| from x = 0, θ = 0: {r['offset']:.3g}"]
        if "G_error" in r:
            out.append(f"vs (A,b,c,d) relative error G {r['G_error']:.2e}, H {r['H_error']:.2e}, "
                       f"A_T {r['A_T_error']:.2e}, Γ_T {r['Gamma_T_error']:.2e}")
        if self.A_T.size:
            out.append(f"spectrum     |eig(A_T)| max {r['rho_A_T']:.4g}")
        if r.get("step_dependence") is not None:
            out.append(f"step check   a probe period at τ/{REFINE} changes the end state by {r['step_dependence']:.2g} "
                       "(relative; the exporter's solver at the communication step)")
        if r.get("events"):
            out.append(f"events       {r['events']} handled during the probes (Model Exchange)")
        for text in r.get("stop", []):
            out.append(f"UNFIT        {text}")
        return out


@dataclass
class _Run:
    y: np.ndarray           # on the identification times (grid ∪ sample times)
    x1: np.ndarray
    y2: np.ndarray | None = None
    x2: np.ndarray | None = None


def _real_dac(dac: Dac) -> Dac:
    return replace(dac, basis=replace(dac.basis, kind="real"))


def identify(plant: FmuPlant, dac: Dac, times: np.ndarray | None = None, amplitude: float = 1.0,
             known: StateSpace | None = None, seed: int = 0, state_method: str = "auto",
             warn: bool = True, progress: Callable[[int, int], None] | None = None) -> IdentifiedModel:
    """Probe ``plant`` (reset between probes) and return the identified model.

    ``times``: the controller's sample times (relative to the period start) to identify besides
    the communication grid.  ``state_method``: 'auto' (set states if possible, else reached),
    'set' or 'reached'.  ``known``: (A, b, c, d) to compare against.  ``progress(done, total)``: after
    each probe, in probe periods (the total is the plan; the step check may add n + 1 refined probes).
    """
    rdac = _real_dac(dac)
    T, L = dac.basis.period, dac.steps_per_period
    grid = np.arange(L + 1) * dac.step
    all_times = grid if times is None else np.union1d(grid, np.clip(np.asarray(times, dtype=float), 0, T))
    N, n = dac.basis.n_coeffs, plant.n_states
    method = state_method
    if n == 0:
        method = "static"      # no states: y depends on this period's input only (checked below)
    elif method == "auto":
        method = "set" if plant.state_setting else "reached"
    if method == "set" and not plant.state_setting:
        raise FmuSetupError(f"the FMU {plant.md.modelName!r} cannot be put into a chosen state (its states are "
                            "not Model Exchange states and take no start values); use state_method='reached'")
    two = method in ("reached", "static")
    count = [0]
    events = [0]
    planned = (1 + two) * (1 + N + (n if method == "set" else 0) + 2 + (1 if plant.interface == "cs" else 0))

    def run(theta: np.ndarray, x0: np.ndarray | None = None, dac_used: Dac = rdac) -> _Run:
        plant.reset(initial_state=x0)
        count[0] += 1 + two
        before = _events(plant)
        tr = plant.advance(0, DacOutput.of(dac_used, theta), extra_times=all_times)
        events[0] += _events(plant) - before
        r = _Run(tr.y_extra.copy(), plant.state())
        if two:
            tr2 = plant.advance(1, DacOutput.of(dac_used, np.zeros(N)), extra_times=all_times)
            r.y2, r.x2 = tr2.y_extra.copy(), plant.state()
        if progress:
            progress(count[0], max(planned, count[0]))
        return r

    zero = np.zeros(N)
    x_zero = np.zeros(n) if method == "set" else None
    if progress:
        progress(0, planned)           # the work starts: said at once, also off a terminal
    base = run(zero, x_zero)
    a = float(amplitude)
    probes = [run(a * np.eye(N)[m], x_zero) for m in range(N)]
    G = np.column_stack([(p.y - base.y) / a for p in probes])
    Gamma_T = np.column_stack([(p.x1 - base.x1) / a for p in probes])
    report: dict[str, Any] = {"state_method": "set through " + ("Model Exchange states" if plant.state_setting == "me"
                                                                else "start values")
                              if method == "set" else "reached states (ΔX₁ = Γ_T)", "amplitude": a}
    if method == "static":
        H, A_T = np.zeros((len(all_times), 0)), np.zeros((0, 0))
        memory = max(float(np.max(np.abs(p.y2 - base.y2))) for p in probes)
        scale = float(np.max(np.abs(G))) * a
        if memory > 1e-6 * max(scale, 1e-300):
            raise FmuSetupError(f"the FMU {plant.md.modelName!r} declares no continuous states, but its output "
                                f"still moves a period after a probe input ended (|Δy| = {memory:.3g} against "
                                f"{scale:.3g} during the probe): it has memory the sensor cannot read. "
                                + STATES_OPTIONS)
        offset = float(np.max(np.abs(base.y)))
        report["state_method"] = "none (a static plant: no states, checked to have no memory)"
    elif method == "set":
        free = [run(zero, a * np.eye(n)[i]) for i in range(n)]
        H = np.column_stack([(f.y - base.y) / a for f in free])
        A_T = np.column_stack([(f.x1 - base.x1) / a for f in free])
        offset = float(np.max(np.abs(base.y)))
    elif not np.all(np.isfinite(Gamma_T)):     # the probes blew up: model_checks stops the run
        H, A_T, offset = np.full((len(all_times), n), np.nan), np.full((n, n), np.nan), float("nan")
    else:
        dX1 = Gamma_T * a
        sv = np.linalg.svd(dX1, compute_uv=False)
        if sv[-1] <= 1e-9 * sv[0]:
            raise FmuSetupError(f"the states of {plant.md.modelName!r} are not all reachable from the input "
                                f"over one period (singular values of Γ_T: {sv}); H cannot be identified by "
                                "reached states — set plant.states to a minimal state, or give (A, b, c, d) "
                                "with plant.model_source = 'config'")
        pinv = np.linalg.pinv(dX1)
        H = np.column_stack([p.y2 - base.y2 for p in probes]) @ pinv
        A_T = np.column_stack([p.x2 - base.x2 for p in probes]) @ pinv
        report["reached_condition"] = float(sv[0] / sv[-1])
        # affine offset: base from the FMU's initial state x_init, y_base = H x_init + offset
        offset = float(np.max(np.abs(base.y - H @ plant_state_after_reset(plant))))

    # -- quality: superposition and scaling with a random θ (and x) --------------------------------
    rng = np.random.default_rng(seed)
    theta_r = rng.standard_normal(N)
    theta_r *= a / np.linalg.norm(theta_r)
    x_r = None
    if method == "set":
        x_r = rng.standard_normal(n)
        x_r *= a / np.linalg.norm(x_r)
    combo = run(theta_r, x_r if method == "set" else None)
    predicted = G @ theta_r + (H @ x_r if x_r is not None else 0.0)
    superposition = _rel(combo.y - base.y, predicted)
    scaled = run(3.0 * theta_r, 3.0 * x_r if x_r is not None else x_zero)
    scaling = _rel(scaled.y - base.y, 3.0 * (combo.y - base.y))
    if two:  # the reached-state identity: free response after the combo period
        superposition = max(superposition, _rel(combo.y2 - base.y2, H @ (combo.x1 - base.x1)))
    memory = None
    if method == "set":      # do the named states determine the future?  From the state a history reached,
        plant.reset(initial_state=x_zero)      # set anew, the free response must be the history's continuation
        plant.advance(0, DacOutput.of(rdac, theta_r), extra_times=all_times)
        x_reached = plant.state()
        continued = plant.advance(1, DacOutput.of(rdac, zero), extra_times=all_times).y_extra.copy()
        plant.reset(initial_state=x_reached)
        restarted = plant.advance(0, DacOutput.of(rdac, zero), extra_times=all_times).y_extra
        count[0] += 3
        with np.errstate(all="ignore"):
            ref = max(float(np.linalg.norm(continued)), float(np.linalg.norm(combo.y - base.y)), 1e-300)
            memory = float(np.linalg.norm(restarted - continued) / ref)
    linear = max(superposition, scaling) <= LINEARITY_TOLERANCE
    rho = float(np.max(np.abs(np.linalg.eigvals(A_T)))) if n and np.all(np.isfinite(A_T)) else 0.0
    name = plant.md.modelName
    findings = finite_and_responsive(name, G, H, A_T, plant.u_var.name, plant.y_var.name, Gamma_T)
    dependence = rho_refined = needed = None
    if not findings and plant.interface == "cs":
        dependence, rho_refined, needed = _step_dependence(plant, rdac, a, x_zero, method, run, probes[0])
    if not findings and (dependence is not None or rho > UNSTABLE):
        findings += step_findings(name, dependence or 0.0, rho, rho_refined, L, plant.md.modelExchange is not None,
                                  needed)
    if not findings and memory is not None and memory > LINEARITY_TOLERANCE:
        findings.append(Finding("warn", hidden_state_text(name, memory, [v.name for v in plant.states],
                                                          bool(plant.states_given))))
    report.update(superposition=superposition, scaling=scaling, offset=offset, linear=linear, memory=memory,
                  probes=count[0], n_states=n, n_coeffs=N, tolerance=LINEARITY_TOLERANCE,
                  fmu=name, interface=plant.interface, rho_A_T=rho, step_dependence=dependence,
                  events=events[0], stop=[f.text for f in findings if f.severity == "stop"],
                  checks=[f.text for f in findings if f.severity == "warn"])
    if known is not None:
        ref = PeriodModel(known, rdac)
        report.update(G_error=_rel(G, ref.G(all_times)), H_error=_rel(H, ref.H(all_times)),
                      A_T_error=float(np.linalg.norm(A_T - ref.A_T) / max(1.0, np.linalg.norm(ref.A_T))), Gamma_T_error=_rel(Gamma_T, ref.Gamma_T))
    scale = float(np.max(np.abs(G))) if G.size else 1.0
    if offset > 1e-9 * max(scale, 1e-300) and not report["stop"]:
        report["offset_warning"] = (
            f"plant FMU {plant.md.modelName!r} is affine: from x = 0 with u = 0 its output reaches "
            f"|y| = {offset:.3g}; the controller's model y = H x + G θ has no offset term. Move the operating "
            "point to the origin with plant.parameters (e.g. rest positions or reference levels)")
        if warn:
            warnings.warn(report["offset_warning"], NonlinearPlantWarning, stacklevel=2)
    if not linear and not report["stop"]:
        causes = nonlinearity_causes(events[0], dependence, bool(plant.states_given),
                                     [v.name for v in plant.states], scaling, memory, LINEARITY_TOLERANCE)
        report["warning"] = (f"plant FMU {name!r} is not linear: superposition residual {superposition:.2e}, "
                             f"scaling residual {scaling:.2e} (relative, tolerance {LINEARITY_TOLERANCE:g}; probes "
                             f"of amplitude {a:g} around x = 0, u = 0). Likely cause"
                             + ("s, most likely first: " if len(causes) > 1 else ": ")
                             + "; ".join(f"({i + 1}) {c}" for i, c in enumerate(causes)))
        if warn:
            warnings.warn(report["warning"], NonlinearPlantWarning, stacklevel=2)
    if warn:
        for text in report["checks"]:
            warnings.warn(text, PlantModelWarning, stacklevel=2)
    plant.reset()
    return IdentifiedModel(dac, all_times, G, H, A_T, Gamma_T, report)


def _events(plant: FmuPlant) -> int:
    """Events the Model Exchange master has handled on this instance since it was made (not the initial one)."""
    me = getattr(plant, "me", None)
    return 0 if me is None else sum(v for kind, v in me.events.items() if kind != "initial")


def _step_dependence(plant: FmuPlant, rdac: Dac, a: float, x_zero, method: str, run,
                     coarse: _Run) -> tuple[float | None, float | None, int | None]:
    """How much a probe period's result changes at τ/REFINE (``model_checks``): ``coarse`` is the G probe
    θ = a·e₀ at τ, a constant input, the same for every DAC and step, so what changes is the FMU's solver
    alone.  When it changes by more than STEP_WARN: the refined |eig(A_T)| (if the states can be set) and
    the steps per period that bring it below STEP_WARN (``model_checks.steps_needed``, from a third probe at
    τ/2 that measures the solver's order).  (None, None, None) when the FMU refuses the smaller step."""
    theta = a * np.eye(rdac.basis.n_coeffs)[0]
    L = rdac.steps_per_period

    def at(steps: int):
        return run(theta, x_zero, dac_used=replace(rdac, steps_per_period=steps))

    try:
        refined = at(REFINE * L)
    except FmuError:           # an FMU that takes only its own step size: nothing to compare
        plant.log.append(f"[cosim] the step check at τ/{REFINE} was refused by the FMU and skipped")
        return None, None, None
    dependence = _change(coarse, refined)
    rho_refined = needed = None
    if dependence > STEP_WARN:
        try:
            needed = steps_needed(L, dependence, _change(at(2 * L), refined), STEP_WARN)
        except FmuError:
            needed = None
    if method == "set" and dependence > STEP_WARN:
        n = plant.n_states
        zero = np.zeros(rdac.basis.n_coeffs)
        fine = replace(rdac, steps_per_period=REFINE * L)
        base = run(zero, np.zeros(n), dac_used=fine)
        cols = [(run(zero, a * np.eye(n)[i], dac_used=fine).x1 - base.x1) / a for i in range(n)]
        A_fine = np.column_stack(cols)
        rho_refined = float(np.max(np.abs(np.linalg.eigvals(A_fine)))) if np.all(np.isfinite(A_fine)) else np.inf
    return dependence, rho_refined, needed


def _change(coarse: _Run, refined: _Run) -> float:
    """The relative change of a probe's end state and output between two steps (inf if not finite)."""
    dependence = _rel(np.append(coarse.x1, coarse.y), np.append(refined.x1, refined.y))
    return dependence if np.isfinite(dependence) else np.inf


def plant_state_after_reset(plant: FmuPlant) -> np.ndarray:
    plant.reset()
    return plant.state()
