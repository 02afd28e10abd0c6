"""What a run gives: metrics, attribution, the report and its MCAP recording."""
