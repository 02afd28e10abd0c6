"""Commissioning a robot before its first run (docs/commissioning.md).

  master.py     the commissioning CAN master: Commands + Sync to the nodes, raw Feedback / Heartbeats back
  procedure.py  Discover and Identify: the bounded test motions, run through a Master
  analysis.py   pure: measurements + build -> findings, the per-segment table and the calibration section
  report.py     the report text and the calibrated build written as a new file (with its diff)
"""
