# @package _global_
# Environment-map table: w/o env. map (reverse sides in a flat colour).
augment:
  edit: {envmap: none}
# Where this run sits in the paper's tables (vusnet-compare).
paper: {table: envmap, row: "w/o Env. Map"}
