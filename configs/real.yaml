# The shipped default weights (python/tenext/weights/tenext_kitti_rellis_sim.pt, CC BY-NC-SA 3.0):
# TE-NeXt fine-tuned from the simulator-only shipped weights on ALL shared real labelled scans
# (11 SemanticKITTI frames, 2 RELLIS-3D frames; the 50-point crop is a duplicate of seq 00 and is
# left out) plus 16 simulated scans. This is a separate run from the held-out cross-validation
# (configs/kitti_finetune.yaml via tenext.training.crossval), whose numbers the README reports.
# Epoch and threshold come from 20 simulated validation scans (seeds 160-179) that no training
# run has seen, so no real frame is used twice. Run from the repository root with ../shared beside it:
#   python -m tenext.train --config configs/real.yaml
#   python -m tenext.training.export runs/real/last.pt python/tenext/weights/tenext_kitti_rellis_sim.pt
# (the final epoch of the fixed 20-epoch budget is shipped; best.pt would pick by simulated validation F1)
out_dir: runs/real
seed: 0
threads: 2
data:
  train:
    - ../shared/data/real/semantickitti/seq-unknown_000056_parallel-3d-ground-seg/000056.bin
    - ../shared/data/real/semantickitti/seq00_000000_mini-kitti/000000.bin
    - ../shared/data/real/semantickitti/seq01_000000_mini-kitti/000000.bin
    - ../shared/data/real/semantickitti/seq02_000000_mini-kitti/000000.bin
    - ../shared/data/real/semantickitti/seq03_000000_mini-kitti/000000.bin
    - ../shared/data/real/semantickitti/seq04_000000_mini-kitti/000000.bin
    - ../shared/data/real/semantickitti/seq05_000000_mini-kitti/000000.bin
    - ../shared/data/real/semantickitti/seq06_000000_mini-kitti/000000.bin
    - ../shared/data/real/semantickitti/seq07_000000_mini-kitti/000000.bin
    - ../shared/data/real/semantickitti/seq09_000000_mini-kitti/000000.bin
    - ../shared/data/real/semantickitti/seq10_000000_mini-kitti/000000.bin
    - ../shared/data/real/rellis3d/seq00000-likely_000104_official-utils-example/000104.bin
    - ../shared/data/real/rellis3d/lidar-example_000001_cloudanalyzer/000001.bin
  synthetic_train: 16
  synthetic_val: 20
  synthetic_seed: 144
  synthetic_dir: runs/synthetic-cache
  augment_yaw: true
  augment_flip: true
  augment_scale: 0.05
  augment_jitter: 0.01
model:
  name: tenext
  init: python/tenext/weights/tenext_sim.pt
optim:
  lr: 0.0005
  weight_decay: 0.05
  batch_size: 2
  epochs: 20
  t0_epochs: 20
  patience: 20
