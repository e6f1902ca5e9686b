"""BipedalWalker-v3 (gymnasium Box2D, normal terrain): the paper's third case study (§8.3)."""
