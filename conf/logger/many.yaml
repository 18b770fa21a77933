# Several loggers at once: add any of csv, tensorboard, mlflow, wandb here (or logger=[csv,mlflow] on the
# command line).
defaults:
  - csv
  - tensorboard
