"""DVC stages of the sensing area, one module per stage (the stage table: ``edgeflow.pipeline``)."""
