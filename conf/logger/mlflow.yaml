# MLflow with a local file store under outputs/mlflow (needs the `mlflow` extra: pip install 'vusnet[mlflow]').
#   mlflow ui --backend-store-uri file:outputs/mlflow
mlflow:
  _target_: lightning.pytorch.loggers.MLFlowLogger
  experiment_name: ${task_name}
  run_name: null
  tracking_uri: file:${paths.output_root}/mlflow
  save_dir: null
  log_model: false
  prefix: ""
