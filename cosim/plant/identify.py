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
from typing import Any

import numpy as np

from ..model.basis import Basis
from ..model.dac import Dac
from .errors import FmuSetupError
from .fmu import FmuPlant
from .interface import DacOutput
from ..model.lti import PeriodModel, StateSpace

#: relative superposition/scaling residual above which the plant counts as nonlinear
LINEARITY_TOLERANCE = 1e-6


class NonlinearPlantWarning(UserWarning):
    """The FMU failed the linearity checks: the loop runs on the identified linearisation."""


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    nb = np.linalg.norm(b)
    return float(np.linalg.norm(a - b) / nb) if nb > 0 else float(np.linalg.norm(a - b))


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
        out.append(f"spectrum     |eig(A_T)| max {np.max(np.abs(np.linalg.eigvals(self.A_T))):.4g}")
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
             warn: bool = True) -> IdentifiedModel:
    """Probe ``plant`` (reset between probes) and return the identified model.

    ``times``: the controller's sample times (relative to the period start) to identify besides
    the communication grid.  ``state_method``: 'auto' (set states if possible, else reached),
    'set' or 'reached'.  ``known``: (A, b, c, d) to compare against.
    """
    rdac = _real_dac(dac)
    T, L = dac.basis.period, dac.steps_per_period
    grid = np.arange(L + 1) * dac.step
    all_times = grid if times is None else np.union1d(grid, np.clip(np.asarray(times, dtype=float), 0, T))
    N, n = dac.basis.n_coeffs, plant.n_states
    method = state_method
    if method == "auto":
        method = "set" if plant.state_setting else "reached"
    if method == "set" and not plant.state_setting:
        raise FmuSetupError(f"the FMU {plant.md.modelName!r} cannot be put into a chosen state (its states are "
                            "not Model Exchange states and take no start values); use state_method='reached'")
    two = method == "reached"
    count = [0]

    def run(theta: np.ndarray, x0: np.ndarray | None = None) -> _Run:
        plant.reset(initial_state=x0)
        count[0] += 1 + two
        tr = plant.advance(0, DacOutput.of(rdac, theta), extra_times=all_times)
        r = _Run(tr.y_extra.copy(), plant.state())
        if two:
            tr2 = plant.advance(1, DacOutput.of(rdac, np.zeros(N)), extra_times=all_times)
            r.y2, r.x2 = tr2.y_extra.copy(), plant.state()
        return r

    zero = np.zeros(N)
    x_zero = np.zeros(n) if method == "set" else None
    base = run(zero, x_zero)
    a = float(amplitude)
    probes = [run(a * np.eye(N)[m], x_zero) for m in range(N)]
    G = np.column_stack([(p.y - base.y) / a for p in probes])
    Gamma_T = np.column_stack([(p.x1 - base.x1) / a for p in probes])
    report: dict[str, Any] = {"state_method": "set through " + ("Model Exchange states" if plant.state_setting == "me"
                                                                else "start values")
                              if method == "set" else "reached states (ΔX₁ = Γ_T)", "amplitude": a}
    if method == "set":
        free = [run(zero, a * np.eye(n)[i]) for i in range(n)]
        H = np.column_stack([(f.y - base.y) / a for f in free])
        A_T = np.column_stack([(f.x1 - base.x1) / a for f in free])
        offset = float(np.max(np.abs(base.y)))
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
    linear = max(superposition, scaling) <= LINEARITY_TOLERANCE
    report.update(superposition=superposition, scaling=scaling, offset=offset, linear=linear,
                  probes=count[0], n_states=n, n_coeffs=N, tolerance=LINEARITY_TOLERANCE,
                  fmu=plant.md.modelName, interface=plant.interface)
    if known is not None:
        ref = PeriodModel(known, rdac)
        report.update(G_error=_rel(G, ref.G(all_times)), H_error=_rel(H, ref.H(all_times)),
                      A_T_error=float(np.linalg.norm(A_T - ref.A_T) / max(1.0, np.linalg.norm(ref.A_T))), Gamma_T_error=_rel(Gamma_T, ref.Gamma_T))
    scale = float(np.max(np.abs(G))) if G.size else 1.0
    if offset > 1e-9 * max(scale, 1e-300):
        report["offset_warning"] = (
            f"plant FMU {plant.md.modelName!r} is affine: from x = 0 with u = 0 its output reaches "
            f"|y| = {offset:.3g}; the controller's model y = H x + G θ has no offset term. Move the operating "
            "point to the origin with plant.parameters (e.g. rest positions or reference levels)")
        if warn:
            warnings.warn(report["offset_warning"], NonlinearPlantWarning, stacklevel=2)
    if not linear:
        report["warning"] = (f"plant FMU {plant.md.modelName!r} is not linear: superposition residual "
                             f"{superposition:.2e}, scaling residual {scaling:.2e} (relative, tolerance "
                             f"{LINEARITY_TOLERANCE:g}; probes of amplitude {a:g} around x = 0, u = 0); the "
                             "controller runs on the linearisation identified at that amplitude")
        if warn:
            warnings.warn(report["warning"], NonlinearPlantWarning, stacklevel=2)
    plant.reset()
    return IdentifiedModel(dac, all_times, G, H, A_T, Gamma_T, report)


def plant_state_after_reset(plant: FmuPlant) -> np.ndarray:
    plant.reset()
    return plant.state()
