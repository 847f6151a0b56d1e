"""jaxplan.planners."""
