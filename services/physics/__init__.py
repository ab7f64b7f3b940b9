"""The shared MuJoCo world: building, stairs, conveyor, box and quadruped, served over Zenoh."""
