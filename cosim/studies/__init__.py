"""Many runs and what they show, one study per entry: the paper's figures (``figures``), the
claim-by-claim reproduction (``reproduce/``), the stability analysis (``stability/``), the
bits-versus-control trade-off (``tradeoff``), the delay study (``delays``), the capacity of a shared
medium (``capacity``) and packetized predictive control under loss (``ppc``); ``runs`` and ``summary_csv`` are what several of them share.

Imports the assembly (``cosim.loop``, ``cosim.config``) and the layers below, never the CLI."""
