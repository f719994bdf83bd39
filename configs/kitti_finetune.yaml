# Fine-tuning TE-NeXt on real SemanticKITTI frames from the simulator pre-training (configs/sim.yaml).
# Used per fold by the sequence cross-validation (data.train / data.val are set per fold there):
#   python -m tenext.training.crossval --config configs/kitti_finetune.yaml --init runs/sim/best.pt \
#     --folds 5 --val 2 --out runs/kitti-cv --exclude 000056 --exclude crop50pts ../shared/data/real/semantickitti
# 16 simulated scans stay in every epoch so the network keeps what the simulator taught it
# (off-road classes the few urban frames lack). Augmentation is on: 8 real frames are easy to memorise.
out_dir: runs/kitti-finetune
seed: 0
threads: 2
data:
  synthetic_train: 16
  synthetic_seed: 0
  synthetic_dir: runs/synthetic-cache
  augment_yaw: true
  augment_flip: true
  augment_scale: 0.05
  augment_jitter: 0.01
model:
  name: tenext
optim:
  lr: 0.0005
  weight_decay: 0.05
  batch_size: 2
  epochs: 20
  t0_epochs: 20
  patience: 20
