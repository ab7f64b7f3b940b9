"""Path planning with OMPL over a traversability map of the multi-floor world."""
