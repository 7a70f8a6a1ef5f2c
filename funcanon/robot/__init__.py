"""The robot side of the paper's component E: the safety layer every command passes, and the paced control loop
that feeds a driver (the PyBullet sim over its service, or a real Franka)."""
