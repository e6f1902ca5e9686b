"""LunarLander-v3 (gymnasium Box2D): the paper's second case study (§8.2)."""
