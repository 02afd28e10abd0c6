"""The daemon's runtime: clocks, the fixed-rate loop, the state machine and guards, mode selection
off the control thread, real-time knobs. No zenoh or python-can imports here (see ports.py)."""
