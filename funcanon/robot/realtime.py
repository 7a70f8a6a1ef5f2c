"""The real-time scheduler for the threads that stand for a robot's control path (the gateway's control loop, the
sim that plays the robot): other processes on the machine then delay them less."""

from __future__ import annotations

import os


def run_realtime(priority: int) -> str:
    """Put the calling thread under SCHED_FIFO at `priority` (1-99; 0 leaves it as it is), and the threads it
    starts afterwards with it (they inherit the policy). Returns how it is scheduled, in words; without the
    privilege (CAP_SYS_NICE) it stays normally scheduled and says why."""
    if priority <= 0:
        return "normal scheduling"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # 0: the calling thread
    except OSError as e:  # EPERM without the privilege, EINVAL for a priority out of 1-99
        return f"normal scheduling (SCHED_FIFO priority {priority} refused: {e.strerror or e})"
    return f"SCHED_FIFO priority {priority}"
