"""Studies over many ship problems: sampling, Monte Carlo statistics, sharded datasets, the learned
warm start and the benchmark."""
