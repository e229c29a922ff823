"""lapctl.sim."""
