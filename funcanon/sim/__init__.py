"""PyBullet simulation (the paper's component E in sim). Today: the world — Franka Panda, table, objects with
convex collision parts, IK control, a constraint grasp, liquid particles. Tasks, the expert, tracking and the
service are the rest of issue 4."""
