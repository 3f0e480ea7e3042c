"""DVC stages of the data area, one module per stage (the stage table: ``edgeflow.pipeline``)."""
