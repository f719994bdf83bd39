# The simulator-only weights, fine-tuned for the navigation loop (shipped as tenext_sim.pt from session 5 on).
# configs/sim.yaml's scans start in the open (no obstacle within 3 m, no hill, ditch or pond within
# 4-8 m), but the closed loop senses from wherever the robot stands: beside logs, rocks, steps and
# slopes. Those scans put hazards right beside the sensor and draw more of the low obstacles (logs,
# rocks, passable-looking steps) that the first weights called traversable. Same scene generator
# otherwise, so the held-out seeds 1000-1019 of configs/sim.yaml still measure the general case.
#   python -m tenext.train --config configs/sim_nav.yaml
#   python -m tenext.training.export runs/sim_nav/best.pt python/tenext/weights/tenext_sim.pt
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
