"""Simulated houses: floor plans, furniture, maps, pybullet scenes, sensors, motion."""
