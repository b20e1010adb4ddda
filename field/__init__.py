"""field/: the world the robots do not see (fields, grids, loaders, metrics)."""
