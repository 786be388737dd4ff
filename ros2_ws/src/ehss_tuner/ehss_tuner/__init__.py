"""ABC optimiser, objective, model and HIL evaluators and the tuner node."""
