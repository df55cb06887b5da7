"""ml_collections training configs (issue 5)."""
