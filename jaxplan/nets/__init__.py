"""jaxplan.nets."""
