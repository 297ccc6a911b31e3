"""The paper's mathematics, free of any node: the band-limited basis and its grids, the DAC Ψ, the exact
LTI period maps (G, H, A_T, Γ_T) and the paper's measures (‖·‖₀, the period error integral).

Bottom layer: imports nothing of ``cosim`` outside ``cosim.model``."""
