"""The planners td3x is compared with: RRT-Connect, retiming, teaching, brax SAC and PPO."""
