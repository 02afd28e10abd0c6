"""The build file: its schema, the `Build` type, its sections, calibration, endpoints and checks; the shipped builds (builds/*.yaml)."""
