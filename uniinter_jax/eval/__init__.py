"""Evaluation: the peers' metrics (`metrics`), evaluators and protocols."""
