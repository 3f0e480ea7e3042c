# LeRobot's ACT (filled in by the training stage's config).
name: act
