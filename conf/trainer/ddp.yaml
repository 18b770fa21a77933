defaults:
  - default
strategy: ddp
accelerator: auto
devices: 4
sync_batchnorm: false
