"""Does the loop control?  The open loop on the same plant path, and the verdict ``poor``.

A run that completes is not yet a loop that works.  Three measured facts decide it:

* **the open loop**: the same plant node (the same FMU, interface, DAC and steps, or the exact map),
  from the same initial state, driven with u = 0 for the same periods; its error e = y − r has
  RMS_open (paper eq. for the RMS, the loop's own period integral).  A loop whose RMS is not clearly below RMS_open
  (by less than ``CLEARLY``, 10 %) does little more than sending nothing — an output limiter that
  caps y far below r gives 0.987 against 1.0;
* **the reference**: RMS(e) must be clearly below RMS(r) (by ``CLEARLY``), overall and period by period —
  a loop whose ‖e_k‖ is at least 0.9 ‖r_k‖ in most periods after the first quarter does not track, even
  when its open loop drifts so far that it is "many times better than doing nothing" (a zero reference
  skips this test: the open loop is then the yardstick);
* **the error's trend**: with P ≥ ``MIN_PERIODS`` periods, the mean ‖e_k‖² of the last quarter against
  that of the second quarter (the first holds the start-up transient).  A ratio above ``GROWTH``
  (the RMS doubled) is an error that grows.

Either makes the verdict ``poor`` (after ``failed`` and ``unstable``, which end a run early).
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .control.diagnosis import GAP, LADDER
from .model.metrics import PeriodError, rms
from .model.reference import PeriodSamples
from .plant.interface import DacOutput

#: the loop must bring the RMS below this share of the open loop's to count as controlling
CLEARLY = 0.9
#: the last quarter's mean ‖e‖² over the second quarter's above which the error grows (RMS × 2)
GROWTH = 4.0
#: fewer periods than this give no trend
MIN_PERIODS = 8


def open_loop(plant, dac, reference: Callable[[np.ndarray], np.ndarray], periods: int,
              progress: Callable[[int, int], None] | None = None) -> list[float]:
    """‖e_k‖² with u = 0 on ``plant`` (a fresh plant node), period by period; stops once not finite.
    ``progress(done, total)`` before the first period and after each."""
    T = dac.basis.period
    period_error = PeriodError(dac)          # u = 0 throughout: no jump, whatever the feedthrough
    zero = DacOutput.of(dac, np.zeros(dac.basis.n_coeffs))
    r = PeriodSamples(reference, T, dac.knot_times, periods=periods)
    out: list[float] = []
    if progress:
        progress(0, periods)
    with np.errstate(all="ignore"):
        for k in range(periods):
            trace = plant.advance(k, zero)
            e = trace.y - r(k)
            out.append(period_error(e, trace.u, trace.u_left))
            if progress:
                progress(k + 1, periods)
            if not np.isfinite(out[-1]):
                break
    return out


def growth(error_sq: list[float]) -> float | None:
    """Mean ‖e‖² of the last quarter over the second quarter (None below ``MIN_PERIODS`` periods)."""
    P = len(error_sq)
    if P < MIN_PERIODS:
        return None
    q = P // 4
    early, late = float(np.mean(error_sq[q:2 * q])), float(np.mean(error_sq[-q:]))
    return late / early if early > 0 else (np.inf if late > 0 else 1.0)


def judge_run(result, progress: Callable[[int, int], None] | None = None,
              diagnose: Callable[[], dict] | None = None) -> None:
    """The verdict of a completed ``Result`` with verdict 'ok' (the single-process loop and ``cosim hil``):
    the open loop on a fresh plant node of its configuration (``sim.open_loop``; ``progress(done, total)``
    over its periods), the error's trend.  ``diagnose()``: the ℓ1 problem's diagnosis
    (``cosim.control.diagnosis``), asked for only when the run is poor."""
    from . import open_loop_cache
    from .assemble import build_plant_model, make_plant, plant_fmu_path, reference_function
    from .plant.errors import FmuError
    cfg = result.config
    open_sq = None
    if cfg["sim.open_loop"]:              # run once per plant, DAC, grid and r (cosim.open_loop_cache)
        plant_ss, _, dac = build_plant_model(cfg)
        name = open_loop_cache.key(cfg, plant_fmu_path(cfg, plant_ss))
        open_sq = open_loop_cache.load(name, result.periods)
        if open_sq is None:
            plant = make_plant(cfg, plant_ss, dac)
            try:
                open_sq = open_loop(plant, dac, reference_function(cfg), result.periods, progress)
                open_loop_cache.store(name, result.periods, open_sq)
            except FmuError as err:
                result.extra["open_loop_error"] = f"the open-loop run failed: {err}"
            finally:
                plant.close()
    result.verdict, result.message, facts = judge(result.error_sq, open_sq, cfg["sim.period"],
                                                  reference_sq(cfg, result.periods))
    if result.verdict == "poor":
        diagnosis = diagnose() if diagnose is not None and cfg["control.method"] == "l1" else None
        if diagnosis:
            facts["l1_problem"] = diagnosis
        hints = poor_hints(result, diagnosis)
        if hints:
            facts["what_to_try"] = hints
            result.message += " — what to try: " + "; ".join(hints)
    result.extra["control"] = facts


def poor_hints(result, diagnosis: dict | None = None) -> list[str]:
    """The likely cause of a poor run, from what the run saw (and, for ℓ1, the ``diagnosis`` of its problem:
    μ against μ_max, FISTA's gap), and the keys to try."""
    cfg = result.config
    method = cfg["control.method"]
    mu = cfg["control.mu"]
    d = diagnosis or {}
    mu_max = d.get("mu_max")
    if method == "l1" and result.nonzeros and not any(result.nonzeros):
        if mu_max is not None:
            return [f"θ[k] was 0 in every period: control.mu = {mu:g} is at or above μ_max = ‖2Φᵀα‖ = {mu_max:.3g}, "
                    "the weight above which θ = 0 solves the controller's problem (it scales with the plant's gain "
                    f"and the reference); try control.mu = {mu_max / 10:.2g} (μ_max / 10)"]
        return [f"θ[k] was 0 in every period: the ℓ1 weight control.mu = {mu:g} zeroes every coefficient (or the "
                f"plant's gain is too small for it); try control.mu = {mu / 10:g}, then smaller"]
    hints = []
    if method == "l1" and d.get("gap") is not None:
        its, gap, needed = d["iterations"], d["gap"], d["iterations_needed"]
        if gap > GAP:
            hints.append(f"FISTA stops far from its problem's optimum: after control.iterations = {its} the objective "
                         f"is {gap:.1%} above it (measured at period {d['period']}); "
                         + (f"control.iterations = {needed} brings it within {GAP * 100:g} %" if needed else
                            f"even {LADDER[-1]} iterations do not bring it within {GAP * 100:g} %: the problem is "
                            "badly conditioned"))
        else:
            hints.append(f"FISTA converges (objective {gap:.2%} above the optimum after {its} iterations): the "
                         "iterations are not the cause")
    elif method == "l1" and cfg["control.iterations"] < 100:
        hints.append(f"control.iterations = {cfg['control.iterations']} FISTA steps may stop far from the optimum "
                     "on a plant other than the paper's; try control.iterations = 100")
    if method == "l1":
        hints.append(f"a smaller control.mu than {mu:g} trades sparsity for tracking"
                     + (f" (μ / μ_max = {mu / mu_max:.2g} of the controller's problem)" if mu_max else ""))
    return hints


#: ‖r_k‖² by (r's keys, T, L, hold kind): the same reference for every run of a sweep or a study, kept in a process
_REFERENCE_SQ: dict[tuple, list[float]] = {}
_REFERENCE_SQ_KEYS = 16


def reference_sq(cfg, periods: int) -> list[float]:
    """‖r_k‖² = ∫ r² over each period, with the loop's own quadrature on the knots (r is smooth).  Depends only on
    r, T, L and whether the DAC holds (ZOH splits the quadrature at every knot), so it is computed once per
    process for those and the longest run asked for serves every shorter one."""
    from .assemble import build_plant_model, reference_function
    key = (cfg["reference.offset"], repr(cfg["reference.sin"]), repr(cfg["reference.cos"]), cfg["sim.period"],
           cfg["sim.steps_per_period"], cfg["dac.kind"] == "zoh")
    held = _REFERENCE_SQ.get(key)
    if held is None or len(held) < periods:
        _, basis, dac = build_plant_model(cfg)
        r = PeriodSamples(reference_function(cfg), basis.period, dac.knot_times, periods=periods)
        quad = PeriodError(dac)
        held = [quad(r(k), None, None) for k in range(periods)]
        _REFERENCE_SQ.pop(key, None)
        while len(_REFERENCE_SQ) >= _REFERENCE_SQ_KEYS:
            del _REFERENCE_SQ[next(iter(_REFERENCE_SQ))]
        _REFERENCE_SQ[key] = held
    return held[:periods]


def judge(error_sq: list[float], open_error_sq: list[float] | None, period: float,
          reference_sq: list[float] | None = None) -> tuple[str, str, dict[str, Any]]:
    """(verdict 'ok' or 'poor', the reason, the numbers) of a completed run."""
    closed = rms(np.array(error_sq), period)
    facts: dict[str, Any] = {"rms": closed}
    reasons = []
    if reference_sq is not None and len(reference_sq) == len(error_sq) and any(reference_sq):
        ref = rms(np.array(reference_sq), period)
        facts["reference_rms"] = ref
        if not closed < CLEARLY * ref:
            reasons.append(f"RMS {closed:.4g} is not clearly below the reference's own RMS {ref:.4g} (RMS(e) against "
                           f"RMS(r), less than {1 - CLEARLY:.0%} lower): the output does not follow r")
        q = len(error_sq) // 4
        e2, r2 = np.array(error_sq[q:]), np.array(reference_sq[q:])
        judged = r2 > 0
        bad = int(np.sum(e2[judged] >= CLEARLY ** 2 * r2[judged]))
        facts["periods_not_tracking"] = bad
        if judged.any() and bad > 0.5 * judged.sum() and closed < CLEARLY * ref:
            reasons.append(f"‖e_k‖ ≥ {CLEARLY:g} ‖r_k‖ in {bad} of the {int(judged.sum())} periods after the first "
                           "quarter: the loop does not track")
    if open_error_sq is not None:
        opened = rms(np.array(open_error_sq), period) if np.all(np.isfinite(open_error_sq)) else float("inf")
        facts["open_loop_rms"] = opened
        if not closed < CLEARLY * opened:
            reasons.append(f"RMS {closed:.4g} is not clearly better than the open loop's {opened:.4g} (u = 0 on the "
                           f"same plant; less than {1 - CLEARLY:.0%} lower): the controller does little more than "
                           "sending nothing")
    ratio = growth(error_sq)
    facts["error_growth"] = ratio
    if ratio is not None and ratio > GROWTH:
        P, q = len(error_sq), len(error_sq) // 4
        reasons.append(f"the error grows: mean ‖e‖² of periods {P - q}–{P - 1} is {ratio:.3g}× that of periods "
                       f"{q}–{2 * q - 1}")
    return ("poor" if reasons else "ok"), "; ".join(reasons), facts
