"""The daemon's CAN link over python-can: setup, RX, TX, the guard, tables, trace, several buses."""
