"""jaxplan.diffusion."""
