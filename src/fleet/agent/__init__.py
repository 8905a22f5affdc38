"""The robot-side agent: ARCOS robot link and its process."""
