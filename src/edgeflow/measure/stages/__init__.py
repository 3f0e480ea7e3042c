"""DVC stages of the bench area: ``fidelity-golden`` (host), ``fidelity@precision``,
``benchmark@precision`` (device-bound) and ``feasibility``; one module per stage (see ``edgeflow.pipeline``)."""
