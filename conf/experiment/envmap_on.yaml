# @package _global_
# Environment-map table: reverse sides of opened parts shaded under the image's environment map.
augment:
  edit: {envmap: image}
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: envmap, row: "with Env. Map"}
