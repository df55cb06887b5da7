"""ml_collections training configs."""
