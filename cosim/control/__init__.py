"""The controller K of Fig. 1: FISTA for the ℓ1-ℓ2 problem (Python reference and the cached C kernel),
the L2 law and its truncation.

Imports only ``cosim.model`` (the controller never sees the plant or the wire)."""
