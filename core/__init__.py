"""prism.core: the ground floor (placeholder)."""
