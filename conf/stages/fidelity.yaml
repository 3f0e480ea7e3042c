# @package _global_
fidelity:
  # Largest per-dimension deviation (% of the dataset range) an engine may show and count as faithful.
  max_dim_deviation_pct: 5.0
  # Intra-op threads of the engine runtime (0: the runtime's default).
  threads: 0
