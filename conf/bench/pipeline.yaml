# vusnet-bench pipeline: training samples per second per DataLoader worker, by stage (read + decode, edit,
# labels, collate), at the real resolution. Lists are comma-separated strings: quote them on the command line,
# e.g. bench.workers='1,2,4'.
name: pipeline
root: ""
split: train
images: 8
cars: 10
sizes: 1333x1068,846x677
augments: none,vus,vus_vhi
epochs: 2
passes: 3
workers: "1,2"
batch_size: 2
compare_decode: true
compare_handoff: true
baseline: ""
seed: 0
out: ""
