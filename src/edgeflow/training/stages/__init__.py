"""DVC stages of the training area, one module per stage (the stage table: ``edgeflow.pipeline``)."""
