"""jaxplan: planning with generative models under uncertainty, in JAX."""
