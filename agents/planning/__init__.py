"""agents/planning/: where to go next (GP-UCB, MCTS, boustrophedon, regions, partitions)."""
