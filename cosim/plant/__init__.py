"""The plant P of Fig. 1: an FMU stepped by fmpy or the exact LTI map, identification of G and H by
probing an FMU, and the build of the project's own plant FMUs from ``fmus/``.

Imports only ``cosim.model``."""
