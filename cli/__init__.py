"""prism.cli (placeholder)."""
