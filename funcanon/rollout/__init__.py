"""Rollouts: the closed loop that runs a plan's steps with the policy (`steps`), on a PyBullet world in process
(`world`, `local`, `episode`) or on a robot paced by a control loop (`paced`, the gateway's)."""
