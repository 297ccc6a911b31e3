"""The stability study: when the loop stays bounded, computed and certified.

``l2`` (the L2 loop's spectral radius ρ(F(μ₂)) and where it crosses 1) and ``delay`` (the same with an
actuation delay); ``fista_gain``, ``l1_envelope`` and ``l1`` (the ℓ1 loop's certificate); ``map`` and
``report`` (the empirical map from sweep rows beside the certificate, and ``docs/stability.md``).
``cosim stability`` and ``cosim stability-map`` run them."""
