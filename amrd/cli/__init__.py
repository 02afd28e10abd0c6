"""The `amrd` command: run, check-config, sim, bench, install-service."""
