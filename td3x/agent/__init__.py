"""The learning agent: networks, the TD3 update, exploration noise and replay (any brax Env)."""
