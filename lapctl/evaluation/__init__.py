"""lapctl.evaluation."""
