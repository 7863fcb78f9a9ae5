# Weights & Biases. mode: offline (default: no network; <run folder>/wandb/offline-run-*),
# online, or disabled (tests: no wandb at all). `wandb sync <run folder>/wandb/offline-run-*` uploads.
name: wandb
mode: offline
project: densephys
entity: null
group: null
tags: []
