"""The PPC study's findings: each ``finding_*`` reads the rows' cells (``cells.View``) and states, with the
numbers it computed, what the report's sections show; ``findings`` lists them in the report's order.
"""
from __future__ import annotations

import functools
from typing import Any, Sequence

import numpy as np

from .cells import (View, applied_share, at_rest, bound_horizons, bounded, bounds_text, diverged, diverged_text,
                    fmu_pairs, held, late, law_label, loss_label, mean, on_time, pct, seeds_better, stable_up_to,
                    unstable_defaults)
from .grid import BOUND_LENGTH, EQUAL_RMS, FEW_ITERATIONS, L1_ITERATIONS, METHODS, STABILITY_COMMAND


def finding_where_ppc_helps(v: View) -> list[str]:
    if "l1" not in v.methods or 1 not in v.horizons or len(v.horizons) < 2 or 0.0 not in v.bernoulli:
        return []
    parts = []
    for p, b in v.columns:
        base = v.loss_cell("l1", 1, p, b)
        best = min(v.horizons, key=lambda H: mean(v.loss_cell("l1", H, p, b), "rms"))
        m1, mb = mean(base, "rms"), mean(v.loss_cell("l1", best, p, b), "rms")
        parts.append(f"{loss_label(p, b)}: H = 1 itself ({m1:.4g})" if best == 1 else
                     f"{loss_label(p, b)}: H = {best}, {mb:.4g} against {m1:.4g} ({pct(mb / m1 - 1)}, lower in "
                     f"{seeds_better(v.loss_cell('l1', best, p, b), base)} of {len(base)} seeds)")
    hi, rest = max(v.bernoulli), v.horizons[1:]
    at0 = {H: mean(v.loss_cell("l1", H, 0.0), "rms") for H in v.horizons}
    pen = {H: mean(v.loss_cell("l1", H, hi), "rms") / at0[H] for H in v.horizons}
    lower = [H for H in rest if pen[H] < (1 - EQUAL_RMS) * pen[1]]
    return ["**Where ℓ1 PPC helps:** the horizon with the lowest mean RMS at each loss model, against H = 1 at the "
            "same loss — " + "; ".join(parts) + ". Most of that is there without loss: at p = 0 the mean RMS of "
            + ", ".join(f"H = {H} is {pct(at0[H] / at0[1] - 1)}" for H in rest) + " against H = 1's (the prediction "
            f"over the horizon, not the buffered entries), and the loss penalty, mean RMS at p = {hi:g} over the same "
            "H's at p = 0, is " + ", ".join(f"×{pen[H]:.2f} (H = {H})" for H in v.horizons) + ": "
            + (f"H = {', '.join(map(str, lower))} lowers it by more than {EQUAL_RMS:.0%}." if lower else
               f"no horizon lowers it by more than {EQUAL_RMS:.0%} against H = 1 with hold.")]


def finding_startup(v: View) -> list[str]:
    lossy = [p for p in v.bernoulli if p > 0]
    if "l1" not in v.methods or not lossy or 0.0 not in v.bernoulli:
        return []
    runs = {H: [r for p in lossy for r in v.loss_cell("l1", H, p)] for H in v.horizons}
    every = [r for H in v.horizons for r in runs[H]]
    bad, good = late(every), on_time(every)
    hi = max(v.bernoulli)
    steady = {H: (mean(v.loss_cell("l1", H, 0.0), "rms"), mean(on_time(v.loss_cell("l1", H, hi)), "rms"))
              for H in v.horizons}
    bursts = [r for b in v.bursts for H in v.horizons for r in v.loss_cell("l1", H, v.columns[-1][0], b)]
    out = (f"**What loss costs the ℓ1 loop is mostly its start:** the first periods' θ are dense (the loop starts "
           f"from rest), and of the {len(every)} ℓ1 runs under Bernoulli loss "
           f"(p = {', '.join(f'{p:g}' for p in lossy)}"
           f"), {len(bad)} had no packet applied in period 0 (" + ", ".join(
               f"{len(late(runs[H]))} at H = {H}" for H in v.horizons)
           + f"): their mean RMS is {mean(bad, 'rms'):.4g}, "
           f"the others' {mean(good, 'rms'):.4g}. Over the runs whose period-0 packet arrived, the mean RMS from "
           f"p = 0 to p = {hi:g} goes " + ", ".join(f"{a:.4g} → {b:.4g} (H = {H})" for H, (a, b) in steady.items())
           + (": once started, the loop rides out lost packets with hold or with a plan alike "
              f"(within {EQUAL_RMS:.0%})."
              if all(b <= (1 + EQUAL_RMS) * a for a, b in steady.values()) else "."))
    if bursts:
        out += (f" The Gilbert–Elliott chain starts in its good state: {len(late(bursts))} of its {len(bursts)} ℓ1 "
                "runs lost their first packet.")
    return [out]


def finding_bits(v: View) -> list[str]:
    if "l1" not in v.methods or 0.0 not in v.bernoulli:
        return []
    pay = {H: mean(v.loss_cell("l1", H, 0.0), "payload_bits") for H in v.horizons}
    wire = {H: mean(v.loss_cell("l1", H, 0.0), "wire_bits") for H in v.horizons}
    entry = {H: mean(v.loss_cell("l1", H, 0.0), "nonzero_groups") / H for H in v.horizons}
    h1, top = v.horizons[0], max(v.horizons)
    alike = all(abs(entry[H] / entry[h1] - 1) <= 0.15 for H in v.horizons)
    return ["**What the horizon costs in bits (ℓ1, p = 0):** payload per period " + ", ".join(
        f"{pay[H]:.0f} (H = {H}" + (f", ×{pay[H] / pay[h1]:.2f}" if H != h1 else "") + ")" for H in v.horizons)
        + "; on the wire, with the MAVLink and IP/UDP headers, " + ", ".join(
        f"{wire[H]:.0f}" + (f" (×{wire[H] / wire[h1]:.2f})" if H != h1 else "") for H in v.horizons)
        + ". Nonzero groups per plan entry: " + ", ".join(f"{entry[H]:.2f}" for H in v.horizons) + ": "
        + ("a plan's later entries are about as sparse as its first (within 15 %), so the payload grows about in "
           "proportion to H" if alike else f"a plan's entries are not as sparse as one period's vector, "
           f"{entry[top] / entry[h1]:.2f}× its groups per entry at H = {top}")
        + f"; the headers, paid once per packet, make the wire cost grow ×{wire[top] / wire[h1]:.2f} where the "
        f"payload grows ×{pay[top] / pay[h1]:.2f}."]


def finding_sparsity_claim(v: View) -> list[str]:
    if v.methods != list(METHODS) or 0.0 not in v.bernoulli:
        return []
    pay = {(m, H): mean(v.loss_cell(m, H, 0.0), "payload_bits") for m in METHODS for H in v.horizons}
    dg = {(m, H): mean(v.loss_cell(m, H, 0.0), "datagrams_sent") / v.periods for m in METHODS for H in v.horizons}
    top, h1 = max(v.horizons), v.horizons[0]
    ratio = [pay[("l2", H)] / pay[("l1", H)] for H in v.horizons]
    grow1, grow2 = pay[("l1", top)] / pay[("l1", h1)], pay[("l2", top)] / pay[("l2", h1)]
    smaller = pay[("l1", top)] < pay[("l2", h1)]
    return ["**The sparse-PPC claim (Nagahara, Quevedo & Østergaard, IEEE TAC 2014: sparse plans make small "
            "packets):** at p = 0 the dense L2 plan is " + ", ".join(f"{x:.0f}×" for x in ratio)
            + " the ℓ1 plan's payload at H = " + ", ".join(map(str, v.horizons))
            + f"; the ℓ1 plan of H = {top} ({pay[('l1', top)]:.0f} bits) is "
            + ("smaller" if smaller else "not smaller") + f" than one dense L2 vector ({pay[('l2', h1)]:.0f} bits), "
            f"and takes {dg[('l1', top)]:.3g} datagrams per period against the dense plan's {dg[('l2', top)]:.3g}. "
            + ("So the claim holds as a ratio — sparsity keeps a plan at most "
               f"1/{min(ratio):.0f} of the dense one at "
               "every H — " if min(ratio) > 1 else "So sparsity does not keep the plans smaller here, ")
            + f"but a long plan is not free: from H = {h1} to {top} the ℓ1 plan grows ×{grow1:.2f}, the dense one "
            f"×{grow2:.2f}."]


def finding_l2(v: View) -> list[str]:
    if v.methods != list(METHODS) or len(v.horizons) < 2 or 0.0 not in v.bernoulli:
        return []
    hi, top = max(v.bernoulli), max(v.horizons)
    per = {H: mean(v.loss_cell("l2", H, 0.0), "datagrams_sent") / v.periods for H in v.horizons}
    share = {H: applied_share(v.loss_cell("l2", H, hi)) for H in v.horizons}
    best2 = min(v.horizons[1:], key=lambda H: mean(v.loss_cell("l2", H, 0.0), "rms"))
    best1 = min(v.horizons, key=lambda H: mean(v.loss_cell("l1", H, 0.0), "rms"))
    m2, m1 = mean(v.loss_cell("l2", best2, 0.0), "rms"), mean(v.loss_cell("l1", best1, 0.0), "rms")
    bits = mean(v.loss_cell("l2", best2, 0.0), "payload_bits") / mean(v.loss_cell("l1", best1, 0.0), "payload_bits")
    return ["**Dense L2 PPC:** at p = 0 the L2 loop's mean RMS goes " + ", ".join(
        f"{mean(v.loss_cell('l2', H, 0.0), 'rms'):.4g} (H = {H})" for H in v.horizons)
        + f": with a plan, L2's best ({m2:.4g}, H = {best2}) is " + ("below" if m2 < m1 else "not below")
        + f" ℓ1's best ({m1:.4g}, H = {best1}), at {bits:.0f}× its payload. Its plan is "
        + ", ".join(f"{per[H]:.3g}" for H in v.horizons) + " datagrams, and loss is per "
        f"datagram: at p = {hi:g} the plant applies " + ", ".join(f"{share[H]:.0%}" for H in v.horizons)
        + " of the plans sent ((1 − p)^datagrams: " + ", ".join(
            f"{(1 - hi) ** per[H]:.0%}" for H in v.horizons) + "), and the mean RMS is " + ", ".join(
            f"{mean(v.loss_cell('l2', H, hi), 'rms'):.4g}" for H in v.horizons)
        + f": a dense plan long enough to cover losses is too long to get through them, and at p = {hi:g} the "
        f"H = {top} dense loop does " + ("worse" if mean(v.loss_cell("l2", top, hi), "rms")
                                          > mean(v.loss_cell("l2", 1, hi), "rms") else "better")
        + " than the dense loop without a plan."]


def finding_bursts(v: View) -> list[str]:
    if "l1" not in v.methods or not v.bursts or len(v.horizons) < 2:
        return []
    p = v.columns[-1][0]
    cols = ([(p, None)] if p in v.bernoulli else []) + [(p, b) for b in v.bursts]
    spread = max(float(np.ptp([mean(v.loss_cell("l1", H, p, b), "rms") for b in v.bursts])
                       / mean(v.loss_cell("l1", H, p, v.bursts[0]), "rms")) for H in v.horizons)
    return [f"**Bursts at the same mean loss {p:g} (ℓ1):** mean RMS " + "; ".join(
        f"{loss_label(q, b)}: " + ", ".join(f"{mean(v.loss_cell('l1', H, q, b), 'rms'):.4g}" for H in v.horizons)
        for q, b in cols) + f" (H = {', '.join(map(str, v.horizons))}); the share of periods that ran out of plan "
        "and fell back on hold: " + "; ".join(
        f"{loss_label(q, b)}: " + ", ".join(
            f"{mean(v.loss_cell('l1', H, q, b), 'exhausted_periods') / v.periods:.0%}" for H in v.horizons[1:])
        for q, b in cols) + f" (H = {', '.join(map(str, v.horizons[1:]))})" + (
            f". Across the burst lengths the mean RMS moves by at most {spread:.0%} at any H." if len(v.bursts) > 1
            else ".")]


def finding_iterations(v: View) -> list[str]:
    hi, parts, grows = max(v.bernoulli), [], []
    for H in v.few:
        few, full = v.loss_cell("l1", H, 0.0, iterations=FEW_ITERATIONS), v.loss_cell("l1", H, 0.0)
        if not few or not full:
            continue
        grows.append((H, mean(few, "payload_bits") / mean(full, "payload_bits")))
        parts.append(f"H = {H}: mean RMS {mean(few, 'rms'):.4g} at {mean(few, 'payload_bits'):.0f} payload bits per "
                     f"period against {mean(full, 'rms'):.4g} at {mean(full, 'payload_bits'):.0f} (p = 0), "
                     f"{mean(v.loss_cell('l1', H, hi, iterations=FEW_ITERATIONS), 'rms'):.4g} against "
                     f"{mean(v.loss_cell('l1', H, hi), 'rms'):.4g} (p = {hi:g})")
    if not parts:
        return []
    H, g = max(grows)
    return [f"**ℓ1 with the paper's {FEW_ITERATIONS} FISTA iterations against {L1_ITERATIONS}:** " + "; ".join(parts)
            + f". Stopped after {FEW_ITERATIONS} iterations the H = {H} plan is {g:.1f}× as many bits: a plan is a "
            "larger problem than one period's and FISTA has not made it sparse yet. So every ℓ1 cell here runs "
            f"{L1_ITERATIONS} iterations, H = 1 included" + (
                f" (which makes this study's H = 1 loop better than the paper's at its default {FEW_ITERATIONS})"
                if 1 in v.few and mean(v.loss_cell("l1", 1, 0.0), "rms")
                < mean(v.loss_cell("l1", 1, 0.0, iterations=FEW_ITERATIONS), "rms") else "") + "." if g > 1.5 else
            f"**ℓ1 with the paper's {FEW_ITERATIONS} FISTA iterations against {L1_ITERATIONS}:** " + "; ".join(parts)
            + "."]


def finding_trigger(v: View) -> list[str]:
    out = []
    for H in v.trigger_horizons:
        for p in v.trigger_losses:
            per = v.loss_cell("l1", H, p)
            if not per:
                continue
            m, bits = mean(per, "rms"), mean(per, "payload_bits")
            ev = {th: v.get("trigger", "l1", H, p, threshold=th) for th in v.thresholds}
            ok = [th for th in v.thresholds if mean(ev[th], "rms") <= (1 + EQUAL_RMS) * m]
            head = (f"**Event trigger, H = {H}, p = {p:g}:** periodic sending has mean RMS {m:.4g} at {bits:.0f} "
                    "payload bits per period; ")
            if ok:
                th = min(ok, key=lambda t: mean(ev[t], "payload_bits"))
                e = ev[th]
                out.append(head + f"threshold {th:g} keeps it within {EQUAL_RMS:.0%} ({mean(e, 'rms'):.4g}) at "
                           f"{mean(e, 'payload_bits'):.0f} bits, {1 - mean(e, 'payload_bits') / bits:.0%} fewer, "
                           f"sending in {mean(e, 'packets_sent'):.1f} of {v.periods} periods.")
            else:
                th = min(v.thresholds, key=lambda t: mean(ev[t], "rms"))
                out.append(head + f"no threshold keeps it within {EQUAL_RMS:.0%}; the best, {th:g}, has "
                           f"{mean(ev[th], 'rms'):.4g} at {mean(ev[th], 'payload_bits'):.0f} bits.")
            top = max(v.thresholds)
            out[-1] += (f" Threshold {top:g}" + (" (sending only when the plan runs out)" if H > 1 else "")
                        + f": {mean(ev[top], 'rms'):.4g} at {mean(ev[top], 'payload_bits'):.0f} bits.")
            same = top
            for t in sorted(v.thresholds, reverse=True):        # the thresholds that send as the largest does
                if mean(ev[t], "packets_sent") != mean(ev[top], "packets_sent"):
                    break
                same = t
            if H > 1 and same < top:
                out[-1] += f" From threshold {same:g} on it sends as that one does."
    for p in v.trigger_losses:
        periodic = [(H, v.loss_cell("l1", H, p)) for H in v.horizons if v.loss_cell("l1", H, p)]
        if not periodic or not out:
            continue
        H0, c0 = min(periodic, key=lambda hc: mean(hc[1], "rms"))
        anyway = periodic + [((H, th), v.get("trigger", "l1", H, p, threshold=th))
                             for H in v.trigger_horizons for th in v.thresholds]
        fit = [(k, c) for k, c in anyway if mean(c, "rms") <= (1 + EQUAL_RMS) * mean(c0, "rms")]
        k, c = min(fit, key=lambda kc: mean(kc[1], "payload_bits"))
        what = f"periodic H = {k}" if isinstance(k, int) else f"the event trigger at H = {k[0]}, threshold {k[1]:g}"
        out.append(f"**The fewest bits at the best periodic RMS, p = {p:g}:** the best periodic ℓ1 loop is H = {H0} "
                   f"({mean(c0, 'rms'):.4g} at {mean(c0, 'payload_bits'):.0f} payload bits per period); the cheapest "
                   f"ℓ1 cell within {EQUAL_RMS:.0%} of its RMS is {what} ({mean(c, 'rms'):.4g} at "
                   f"{mean(c, 'payload_bits'):.0f} bits, {mean(c, 'payload_bits') / mean(c0, 'payload_bits'):.0%} of "
                   "them).")
    if out:
        extra = [mean(v.get("trigger", "l1", H, p, threshold=min(v.thresholds)), "state_wire_bits")
                 - mean(v.loss_cell("l1", H, p), "state_wire_bits") for H in v.trigger_horizons
                 for p in v.trigger_losses[:1]]
        out.append("The trigger reads the plant's plan from an extension field of its state frames: those cost "
                   + ", ".join(f"{x:.0f}" for x in extra) + " wire bits per period more than the periodic loop's "
                   f"(H = {', '.join(map(str, v.trigger_horizons))}, p = {v.trigger_losses[0]:g}), on the sensor's "
                   "link.")
    return out


def finding_fmu(v: View) -> list[str]:
    pairs = fmu_pairs(v)
    if not pairs:
        return []
    d = max(abs(f["rms"] / e["rms"] - 1) for f, e in pairs)
    same = all(f["payload_bits"] == e["payload_bits"] for f, e in pairs)
    return [f"**The FMU path:** {len(pairs)} runs re-run on the plant FMU " + (
        "give the exact path's RMS to the CSV's 10 digits" if d == 0 else
        f"differ from the exact path by at most {d:.1g} in relative RMS")
        + (", with the same payload bits" if same else "") + ": the exact path stands for the FMU here."]


def finding_unstable(v: View) -> list[str]:
    lossy = [p for p in v.unstable_losses if p > 0]
    if not v.laws or not lossy:
        return []
    n, hs, h1 = len(v.unstable_seeds), v.unstable_horizons, v.unstable_horizons[0]
    parts = []
    for law in v.laws:
        cell = functools.partial(v.unstable, law)
        gain = {(p, H): held(cell(H, p)) - held(cell(h1, p)) for p in lossy for H in hs[1:]}
        total = (f" (over p = {', '.join(f'{p:g}' for p in lossy)}: " + ", ".join(
            f"{sum(len(diverged(cell(H, p))) for p in lossy)} (H = {H})" for H in hs) + f" of {len(lossy) * n} "
            "runs diverged)")
        if not gain:
            parts.append(f"{law_label(law)}: H = {h1} diverged in " + ", ".join(
                f"{diverged_text(cell(h1, p))} of {n} (p = {p:g})" for p in lossy))
        elif max(gain.values()) > 0:
            p, best = max(gain, key=gain.get)
            parts.append(f"{law_label(law)}: at p = {p:g}, H = {h1} diverged in {len(diverged(cell(h1, p)))} of {n} "
                         "seeds, " + ", ".join(f"H = {H} in {diverged_text(cell(H, p))}" for H in hs[1:])
                         + f"; the bounded runs' mean RMS at H = {best} is {mean(bounded(cell(best, p)), 'rms'):.4g}"
                         + (f" against {mean(cell(best, 0.0), 'rms'):.4g} at p = 0" if cell(best, 0.0) else "")
                         + total)
        else:
            parts.append(f"{law_label(law)}: no horizon kept more runs bounded with a plan applied than H = {h1} at "
                         f"any loss; at p = {lossy[-1]:g} H = {h1} diverged in {len(diverged(cell(h1, lossy[-1])))} "
                         f"of {n}, " + ", ".join(f"H = {H} in {diverged_text(cell(H, lossy[-1]))}" for H in hs[1:])
                         + total)
    out = [f"**The unstable plant, where the plans matter** (poles +0.1 and −5; diverged: ‖x‖ above "
           f"{unstable_defaults()[1]:g}, the run stopped; at rest: the plant applied no plan and never left x = 0): "
           + "; ".join(parts) + ". Bounded is not tracking: see the bounded runs' RMS below."]
    l1s = [law for law in v.laws if law[0] == "l1"]
    if l1s and ("l2", None) in v.laws and 0.0 in v.unstable_losses:
        dense = {H: mean(v.unstable(("l2", None), H, 0.0), "payload_bits") for H in hs}
        ratio = {(law, H): mean(v.unstable(law, H, 0.0), "payload_bits") / dense[H] for law in l1s for H in hs}
        rest = [r for law in v.laws for H in hs for p in v.unstable_losses for r in at_rest(v.unstable(law, H, p))]
        text = (f"**ℓ1 on the unstable plant at {L1_ITERATIONS} FISTA iterations:** at p = 0 its mean RMS is "
                + "; ".join(f"μ = {law[1]:g}: " + ", ".join(f"{mean(v.unstable(law, H, 0.0), 'rms'):.4g}" for H in hs)
                            for law in l1s) + f" (H = {', '.join(map(str, hs))}), L2's " + ", ".join(
                    f"{mean(v.unstable(('l2', None), H, 0.0), 'rms'):.4g}" for H in hs)
                + "; its payload per period over the dense L2 plan's is "
                + "; ".join(f"μ = {law[1]:g}: " + ", ".join(f"{ratio[(law, H)]:.2f}" for H in hs) for law in l1s)
                + ".")
        if len(hs) > 1:
            low = min(ratio[(law, H)] for law in l1s for H in hs[1:])
            text += (f" At H ≥ {hs[1]} every ℓ1 plan is at least {low:.0%} of the dense plan's bits: FISTA has not "
                     f"made it sparse in {L1_ITERATIONS} iterations, and it fragments into about as many datagrams."
                     if low >= 0.5 else "")
            if rest:
                still = all(mean(v.unstable(law, H, 0.0), "rms") >= (1 - EQUAL_RMS) * mean(rest, "rms")
                            for law in l1s for H in hs[1:])
                text += (f" A run at rest has RMS {mean(rest, 'rms'):.4g} (the reference's own)"
                         + (f": without loss the ℓ1 plans of H ≥ {hs[1]} track within {EQUAL_RMS:.0%} of that, no "
                            "better than the plant at rest." if still else "."))
        out.append(text)
    hb = bound_horizons(v)
    if hb:
        l2 = functools.partial(v.unstable, ("l2", None))
        p, q0 = lossy[len(lossy) // 2], v.unstable_losses[0]
        per = {H: mean(l2(H, q0), "datagrams_sent") / mean(l2(H, q0), "packets_sent") for H in hb}
        groups = []
        for H in hb:
            D = stable_up_to(H)
            runs = [r for q in v.unstable_losses for r in l2(H, q) if r["longest_gap"] is not None]
            within = [D is not None and r["longest_gap"] <= D for r in runs]
            groups.append((H, D, [r for r, w in zip(runs, within) if w], [r for r, w in zip(runs, within) if not w]))
        text = (f"**The L2 runs against the proven bounds:** `{STABILITY_COMMAND}` bounds the L2 loop's joint spectral "
                "radius over every pattern of at most D consecutive lost plans (the table below, products up to "
                f"length {BOUND_LENGTH}): " + "; ".join(bounds_text(H) for H in hb) + ". Those are lost plans; here "
                "loss is per datagram and the L2 plan is " + ", ".join(f"{per[H]:.3g}" for H in hb)
                + f" datagrams (H = {', '.join(map(str, hb))}), so at p = {p:g} the plant applied "
                + ", ".join(f"{applied_share(l2(H, p)):.0%}" for H in hb) + " of the plans sent. By each run's longest "
                "gap after its first plan (`longest_gap`: the most consecutive periods without a plan applied), over "
                "every loss: " + "; ".join(
                    f"H = {H}: " + (f"{len(diverged(ins))} of the {len(ins)} runs whose gaps stayed within the proven "
                                    f"D = {D} diverged, " if D is not None else "")
                    + f"{len(diverged(outs))} of the {len(outs)} with longer gaps" for H, D, ins, outs in groups)
                + ".")
        if any(ins for _, _, ins, _ in groups):
            text += (" No run within its proven bound diverged." if not any(diverged(ins) for _, _, ins, _ in groups)
                     else " Some runs within their proven bound diverged: the bounds and the runs disagree.")
        out.append(text)
    return out


def findings(rows: Sequence[dict[str, Any]]) -> list[str]:
    v = View(rows)
    return [*finding_where_ppc_helps(v), *finding_startup(v), *finding_bits(v), *finding_sparsity_claim(v),
            *finding_l2(v), *finding_bursts(v), *finding_iterations(v), *finding_trigger(v), *finding_fmu(v),
            *finding_unstable(v)]
