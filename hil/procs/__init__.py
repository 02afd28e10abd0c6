"""HIL parts in processes of their own: child processes, the cross-process bus, the zenoh router."""
