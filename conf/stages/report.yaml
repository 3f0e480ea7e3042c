# @package _global_
report:
  # Base URL of the MLflow UI that every number links to (`make ui` serves this one).
  mlflow_ui_url: http://127.0.0.1:5000
  # Significance level of the one-sided paired non-inferiority test; intervals cover 1 - alpha.
  alpha: 0.05
  # Non-inferiority margin (fraction: 0.10 = 10 points) a precision's success must be shown to be within.
  noninferiority_margin: 0.10
  # Power the report sizes a cell for (the paired trials a cell needs).
  power: 0.80
  # Eval condition every other is compared against: the PyTorch FP32 reference (an eval.conditions key).
  reference_condition: act_torch_fp32
  # Peak single-core CPU (percentage points) a camera backend may exceed the cheapest by and still win on drops.
  camera_cpu_tolerance_pct: 0.0
  # Largest per-dimension deviation vs FP32 (% of range) a recommended precision may have.
  max_dim_deviation_pct: 5.0
  # Probe ONNX Runtime's INT4 weight-only path (quantize and run a tiny MatMul) when building the report.
  probe_int4: true
  # Resolution of the embedded plots (dots per inch).
  plot_dpi: 110
  # Registered model (MLflow Model Registry) the recommended engine becomes a version of ("" = none).
  registered_model: edgeflow-engine
  # Alias the report moves to that version (deploy with models:/<registered_model>@<alias>).
  registry_alias: recommended
