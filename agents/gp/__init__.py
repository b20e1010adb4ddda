"""agents/gp/: the Gaussian process (kernel, posterior on the grid, hyperparameters)."""
