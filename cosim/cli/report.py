"""The metric lines ``cosim run`` and ``cosim hil`` print for a run: RMS, sparsity, the open loop."""
from __future__ import annotations


def metric_lines(summary: dict, cfg) -> list[str]:
    """RMS error, average sparsity (against the most ‖θ‖₀ can be), and the open loop (u = 0) beside it."""
    from ..model.metrics import nonzero_capacity
    out = [f"RMS error           {summary['rms_error']:.6g}",
           f"average sparsity    {summary['average_sparsity']:.3f} of "
           f"{nonzero_capacity(cfg.n_coeffs, cfg['metrics.nonzero_count'], cfg['basis.kind'])} "
           f"(‖θ‖₀ counts {cfg['metrics.nonzero_count']})"]
    control = summary.get("control") or {}
    if control.get("open_loop_rms") is not None:
        opened, closed = control["open_loop_rms"], summary["rms_error"]
        ratio = f"{opened / closed:.3g}× lower" if closed and closed < opened else "not lower"
        out.append(f"open loop (u = 0)   RMS {opened:.6g} on the same plant: the loop's is {ratio}")
    return out
