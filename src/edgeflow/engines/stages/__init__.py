"""DVC stages of the engines area, one module per stage (the stage table: ``edgeflow.pipeline``)."""
