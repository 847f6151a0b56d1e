"""jaxplan.data."""
