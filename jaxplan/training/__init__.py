"""jaxplan.training."""
