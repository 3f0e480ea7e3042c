# The precision deployed (deploy, sweeps); build-engine builds every precision in engines.precisions.
name: int8
