defaults:
  - default
accelerator: cpu
devices: 1
# The CPU default run: 3 epochs over the built-in world (270 steps of 2 images), validated per epoch.
max_epochs: 3
