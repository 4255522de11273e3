"""Pure-functional simulator pieces: kinematics, LiDAR, knowledge grid, spawning."""
