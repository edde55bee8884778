"""timesight services: perception, mapstore, planner and the robot simulator."""
