"""DVC stages of the control area, one module per stage (the stage table: ``edgeflow.pipeline``)."""
