"""DVC stages of the report area, one module per stage (the stage table: ``edgeflow.pipeline``)."""
