"""The node side of the wire: θ[k] through ``channel``'s codec, MAVLink frames and emulated link, the
receiver rules and the frame accounting; ``channel.*`` configuration keys.

Imports only ``channel`` and ``cosim.model``."""
