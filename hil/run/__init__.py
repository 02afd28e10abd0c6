"""Running a scenario: the rig, lock-step and real-time drivers, serving, the recording."""
