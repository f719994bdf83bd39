# TE-NeXt on simulated scans only: 30 epochs, 23 minutes of training on 2 CPU cores (plus about 8 minutes
# to simulate the 180 scans once; they are cached in synthetic_dir).
# Seeds 0-159 train, 160-179 validate; evaluate on seeds from 1000 on, which training never sees:
#   python -m tenext.data.synthetic --out runs/heldout --seeds 1000:1020
#   python -m tenext.evaluate --weights runs/sim/best.pt runs/heldout --label-map synthetic
out_dir: runs/sim
seed: 0
threads: 2
data:
  synthetic_train: 160
  synthetic_val: 20
  synthetic_seed: 0
  synthetic_dir: runs/synthetic-cache
  augment_yaw: true
  augment_flip: true
model:
  name: tenext
optim:
  lr: 0.001
  weight_decay: 0.05
  batch_size: 4
  epochs: 30
  t0_epochs: 30
  patience: 8
