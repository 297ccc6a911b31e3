"""``cosim capacity``: how many loops one medium carries (``cosim.studies.capacity``), for each plant mix,
controller variant and medium kind over the seeds; writes DIR/fleet.csv, DIR/fleet.md and DIR/fleet.png.

    cosim capacity [--out docs] [--quick] [--workers N | --dask ADDRESS|local] [--quiet]
"""
from __future__ import annotations

from .args import study_command

register = study_command(
    "capacity", help="how many loops a medium carries within 10 %% of their RMS alone (docs/fleet.md)",
    writes="DIR/fleet.csv, DIR/fleet.md, DIR/fleet.png",
    quick="the paper mix, two variants, two media, two seeds, fleets of up to 8", what="the capacity searches",
    unit="search", units="searches", study="cosim.studies.capacity")
