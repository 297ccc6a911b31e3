"""The defaults that the study commands (``cosim figures``, ``cosim delays``, ``cosim reproduce``) print in their
``--help``, kept apart from the studies so that building the command line imports no numpy."""
from __future__ import annotations

#: what the figures and the reproduction run on unless ``--fmu`` or ``--set`` say otherwise: the exact LTI period
#: map and the ideal channel
BASE_SETTINGS = ["plant.model=exact", "channel.enabled=false"]
#: sampling seeds for the Fig. 2 ℓ1 sweep (``cosim.studies.figures``)
FIGURES_SEEDS = 5
#: seeds per point of the delay study (``cosim.studies.delays``)
DELAYS_SEEDS = 5
#: sampling seeds per seed-dependent value of the reproduction (``cosim.studies.reproduce.claims``), and where its
#: report goes
REPRODUCE_SEEDS = 5
REPRODUCE_OUT = "docs/reproduction.md"
