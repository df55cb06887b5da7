"""Evaluation: the peers' metrics (`metrics`), evaluators and protocols."""

# The motion evaluator (FID / Diversity / MultiModality features), imported lazily so that
# `uniinter_jax.eval.metrics` users (the data pipeline) do not pay for flax / optax.
_EVALUATOR_EXPORTS = ("Evaluator", "EvaluatorConfig", "MotionEncoder", "action_label", "motion_features",
                      "train_evaluator", "load_evaluator", "get_or_train_evaluator")


def __getattr__(name):
  if name in _EVALUATOR_EXPORTS:
    from uniinter_jax.eval import evaluator
    return getattr(evaluator, name)
  raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
