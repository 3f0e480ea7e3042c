"""``params.yaml`` from ``conf/``: the Hydra composition (``compose``) and the ``edgeflow config`` verb
(``cli``). Host side only (Hydra), and no stage runs it: it lives outside ``core`` so that editing
the CLI never marks a stage's code as changed.
"""
