"""The closed-loop simulator: geometry, sensors, robot, loop and the study's statistics."""
