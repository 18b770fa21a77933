# @package _global_
# Environment-map table: w/o env. map (reverse sides in a flat colour).
augment:
  edit: {envmap: none}
