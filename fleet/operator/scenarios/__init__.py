"""Scenario files: the planner scenario format and the fleet scenario built on it."""
