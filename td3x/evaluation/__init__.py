"""Scoring trajectories: problem sets, rollouts, trajectory metrics, reports and pictures."""
