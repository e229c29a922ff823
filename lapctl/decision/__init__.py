"""lapctl.decision."""
