"""The simulator: geometry, sensors, robot, worlds and the closed loop."""
