"""The experiments behind docs/experiments/README.md, each in its own module, run
from the repository root as `python -m experiments.NAME ...`. They import the
spine files (env, cors, model, planners, train, evaluate) and keep their own
machinery here; `runner.train_run` is the one way they train."""
