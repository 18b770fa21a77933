# vusnet-parts: annotate CAD models with parts and hinges, draw contact sheets, check annotations.
#   vusnet-parts annotate models_dir=DIR|FILE out=DIR [overrides=DIR] [seed=0] [keep_failed=false]
#   vusnet-parts show models_dir=DIR parts_dir=DIR out=sheet.png [size=256] [per_sheet=16]
#   vusnet-parts check models_dir=DIR parts_dir=DIR [timing=true]
# The leading word is short for command=annotate|show|check.
defaults:
  - _self_
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none

command: null       # annotate | show | check
models_dir: null    # a folder of ApolloCar3D .json/.pkl car models, or one model file
out: null           # annotate: the folder of <model>.json; show: the sheet's PNG path
parts_dir: null     # show / check: the folder of <model>.json annotations
overrides: null     # annotate: folder of <model>.override.json corrections (default: out)
seed: 0             # annotate: surface sampling seed (the output depends only on it)
keep_failed: false  # annotate: also write the models that fail their checks (for inspection)
size: 256           # show: pixels per view
per_sheet: 16       # show: models per sheet
timing: true        # check: also time a fresh annotation of each model

hydra:
  output_subdir: null
  run:
    dir: .
  job:
    chdir: false
