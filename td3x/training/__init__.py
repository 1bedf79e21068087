"""Training runs: settings, the jitted TD3 loop, runs on disk, checkpoints, progress, sharding."""
