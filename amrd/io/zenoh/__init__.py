"""The daemon's zenoh link: the session's config, the link, the router watch."""
