# LeRobot's Diffusion Policy (filled in by the training stage's config).
name: diffusion
