"""What a run leaves behind: the rerun recording (streamed, with its blueprint, read back) and the run
directory files (``summary.json``, ``periods.csv``).

Part of the assembly layer: imports the loop's results and the layers below."""
