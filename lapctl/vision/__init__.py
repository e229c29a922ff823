"""lapctl.vision."""
