"""agents/programs/: the programs around the brain (CLI, config, runner, robot nodes, experiments)."""
