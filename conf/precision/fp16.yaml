# The precision deployed (deploy, sweeps). build-engine, fidelity and benchmark build and measure all four (the matrices in dvc.yaml).
name: fp16
