"""The report's tables, one module per section, each filled from the stage outputs' typed results.

Every builder takes the discovered :class:`~edgeflow.report.sources.PipelineOutputs` and returns a
:class:`~edgeflow.report.model.Table`; a value a stage did not produce is ``—`` and the stage is
named in ``Table.missing``. Numbers link to the MLflow run of the stage output they came from.
Reading a stage's files is :mod:`edgeflow.report.sources`' job (the typed results of the producing
areas); these modules only render.

- :mod:`~.system`: machine, backend, profile, dataset, seeds and versions (the stages' manifests).
- :mod:`~.camera`: legacy vs GStreamer capture (camera-bench's ``runs.json``).
- :mod:`~.convergence`, :mod:`~.select`: ACT vs Diffusion Policy, select's decision.
- :mod:`~.trials`: closed-loop success with Wilson intervals and McNemar (eval's ``summary.json``,
  ``trials.csv``); the closed-loop findings beside it are :mod:`edgeflow.report.closed_loop`.
- :mod:`~.inference`: latency, speed-ups, sizes (``benchmark.json``).
- :mod:`~.export`, :mod:`~.build`: the exported graph, the engine builds.
- :mod:`~.layers`: the INT8 engine's per-component layer precisions (``layers.json``).
- :mod:`~.fidelity`: deviation from FP32 (``fidelity.json``).
- :mod:`~.feasibility`: duty cycle and verdict per precision × n_action_steps (``feasibility.json``).
- :mod:`~.common`: precision order, ``mean ± spread`` cells.
"""
