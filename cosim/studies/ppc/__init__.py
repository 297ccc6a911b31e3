"""Sparse packetized predictive control under packet loss: the PPC study (``cosim ppc``, docs/ppc.md).

Every cell is the paper's preset on the exact LTI path (``plant.model = exact``), one ordinary closed-loop run
per seed (``sim.seed`` draws the ℓ1 controller's samples and the link's losses), with the plan of
``control.horizon = H`` periods (``cosim.control.ppc``) and the plant playing its buffered plan when a packet
is lost (``channel.dropout = hold`` once the plan has run out).  Three families:

* **loss** — H ∈ ``HORIZONS`` × ℓ1 and dense L2 × the loss models: Bernoulli per datagram at each p of
  ``BERNOULLI``, and Gilbert–Elliott bursts at the mean loss ``BURST_LOSS`` with mean burst lengths
  ``BURSTS`` (datagrams; ``loss_bad`` = 1, no loss in the good state: p_bg = 1/b, p_gb = p̄ p_bg / (1 − p̄));
* **iterations** — ℓ1 at the default ``FEW_ITERATIONS`` FISTA iterations (the paper's 10) on the Bernoulli
  grid, for H ∈ ``FEW_ITERATIONS_HORIZONS``: why the study runs ℓ1 at ``L1_ITERATIONS`` at every H;
* **trigger** — event-triggered sending (``cosim.control.trigger``) for ℓ1 at H ∈ ``TRIGGER_HORIZONS``, each
  threshold of ``THRESHOLDS`` (1e9: send only when the plant's plan has run out), at each loss of
  ``TRIGGER_LOSSES``; its periodic reference is the loss family's cell of the same H and loss;

and **fmu**: a few cells of the other families re-run on the plant FMU (``FMU_CELLS``), the same seeds; and
**unstable**: the case where the plans matter, the ``unstable`` preset (poles +0.1 and −5: hold alone does not keep
it), each law of ``UNSTABLE_LAWS`` (ℓ1 at each μ, ``L1_ITERATIONS`` iterations; L2 at the default μ₂) × H ∈
``HORIZONS`` × Bernoulli p ∈ ``BERNOULLI``, the same seeds: how many runs diverged (verdict ``unstable``: ‖x‖ above
``sim.divergence_bound``, the run stops there) and the RMS of the others, beside the L2 loop's proven dropout bounds
(``cosim.studies.stability.dropouts``, computed when the report is rendered: ``cells.proven``).  The grid's constants are ``grid``'s.

One CSV row per (cell, seed), ``grid.run_task`` run on the sweep engine's workers (``cosim.sweep.engine``) or
here; ``report.render`` writes docs/ppc.md from the rows read back from the CSV (tables and ``findings``, every
number computed from the rows, grouped by ``cells.View``) and ``report.plot`` the figures.  ``cosim ppc`` calls
``grid.run_study`` and ``report.write_all`` (``cosim.cli.args.study_command``).
"""
