"""Many runs and what they show: the paper's figures, the claim-by-claim reproduction report and the
stability analysis.

Imports the assembly (``cosim.loop``, ``cosim.config``) and the layers below, never the CLI."""
