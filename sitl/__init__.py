"""The simulated vehicle and world that stand in for a PX4 flight controller in every test."""
