# An experiment, not the shipped weights: the simulator-only weights fine-tuned on scans taken among hazards.
# configs/sim.yaml's scans start in the open (no obstacle within 3 m, no hill, ditch or pond within
# 4-8 m), but the closed loop senses from wherever the robot stands: beside logs, rocks, steps and
# slopes. These scans put hazards right beside the sensor and draw more of the low obstacles (logs,
# rocks) that the shipped weights call traversable. Same scene generator otherwise.
# Measured (session 5, 12 epochs, 11 minutes on 2 cores after 4 minutes simulating the 260 scans):
#   validation F1 on these scenes (seeds 5240-5259): 0.839 (shipped tenext_sim.pt) -> 0.915;
#   held-out seeds 1000-1019 of configs/sim.yaml: 0.954 -> 0.943;
#   zero-shot on the ten real SemanticKITTI frames: 0.965 -> 0.919 (worse: it calls more ground an obstacle);
#   closed loop (benches/bench_navigation.py --weights, configs/real.yaml fine-tuned from it with 32 of
#   these scans): 41/64 reachable goals and 17 collisions, against 44/64 and 25 for the shipped weights.
#   Real cross-validation from these weights (tenext.training.crossval ... --init runs/sim_nav/best.pt,
#   the README's folds and configs/kitti_finetune.yaml): fine-tuned F1 mean 0.970 (min 0.945), mIoU 0.924
#   (min 0.885), RELLIS-3D zero-shot 0.954 / 0.874 -- level with the shipped chain's 0.970 / 0.924 and
#   0.955 / 0.878 -- while the un-fine-tuned F1 drops to 0.916 (from 0.964).
#   Not shipped yet (session 5 ran out of time to re-measure everything the README states about the
#   default weights); shipping them is the next step for the closed loop.
#   python -m tenext.train --config configs/sim_nav.yaml
#   python -m tenext.train --config configs/real.yaml --set out_dir=runs/real_nav --set model.init=runs/sim_nav/best.pt \
#     --set data.synthetic_train=32 --set data.synthetic_seed=5208 \
#     --set "data.synthetic_scene={clear_radius: 0.6, terrain_clear: [2.0, 1.0, 1.0], n_hills: 6, n_steps: 8, n_rocks: 36, n_logs: 12}"
#   python benches/bench_navigation.py --workers 2 --weights runs/real_nav/last.pt
out_dir: runs/sim_nav
seed: 0
threads: 2
data:
  synthetic_train: 240
  synthetic_val: 20
  synthetic_seed: 5000
  synthetic_dir: runs/synthetic-cache
  synthetic_scene:
    clear_radius: 0.6
    terrain_clear: [2.0, 1.0, 1.0]
    n_hills: 6
    n_steps: 8
    n_rocks: 36
    n_logs: 12
  augment_yaw: true
  augment_flip: true
model:
  name: tenext
  init: python/tenext/weights/tenext_sim.pt
optim:
  lr: 0.0005
  weight_decay: 0.05
  batch_size: 4
  epochs: 12
  t0_epochs: 12
  patience: 12
