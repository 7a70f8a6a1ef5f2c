"""Where the objects are: pose trackers with FoundationPose's interface (`depth`: registration and ICP on depth
images; `ground_truth`: a simulator's truth with noise and drops) and the smoothing of their readings
(`filtering`). Nothing here imports the simulator: the sim and the real robot both feed it."""
