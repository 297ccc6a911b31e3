"""Hardware-in-the-loop style: the plant node and the controller node as processes over real UDP
sockets, and the orchestrator behind ``cosim hil``.

Imports the assembly and the layers below, never the CLI or the studies."""
