"""amrctl, the command-line client of amrd over zenoh: the command is amrd.ctl.main (its arguments
amrd.ctl.parser); one module per verb family (status, nodes, monitor, record, plot, foxglove, ...).
See docs/amrctl.md."""
