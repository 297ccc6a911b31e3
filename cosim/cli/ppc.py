"""``cosim ppc``: sparse packetized predictive control under packet loss (``cosim.studies.ppc``): RMS and bits
per period against Bernoulli and burst loss for each horizon H, ℓ1 and dense L2, and the event trigger against
its threshold, over the seeds, on the paper plant and the unstable one; writes DIR/ppc.csv, DIR/ppc.md, DIR/ppc.png,
DIR/ppc_trigger.png and DIR/ppc_unstable.png.

    cosim ppc [--out docs] [--quick] [--workers N | --dask ADDRESS|local] [--quiet]
"""
from __future__ import annotations

from .args import study_command

register = study_command(
    "ppc", help="packetized predictive control: RMS and bits against loss, horizon and trigger threshold "
    "(docs/ppc.md)", writes="DIR/ppc.csv, DIR/ppc.md, DIR/ppc.png, DIR/ppc_trigger.png, DIR/ppc_unstable.png",
    quick="H = 1 and 2, two losses, one burst length, two seeds, 20 periods", what="the study's runs",
    unit="run", units="runs", study="cosim.studies.ppc.grid",
    report="cosim.studies.ppc.report")
