"""What the algorithm, the FAS stack and the baselines share."""
