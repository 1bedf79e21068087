"""The simulation layer: the arm, its cell and the paper's MDP as a brax Env over MJX."""
