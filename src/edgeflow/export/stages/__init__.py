"""DVC stages of the export area, one module per stage (the stage table: ``edgeflow.pipeline``)."""
