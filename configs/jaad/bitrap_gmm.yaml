# BiTraP-GMM on JAAD boxes (Table I): 4-d outputs as two independent bivariate blocks (centre, size).
#   bitrap train configs/jaad/bitrap_gmm.yaml --out runs/jaad_gmm
#   bitrap eval runs/jaad_gmm --split test --samples 20
# 15 observed + 45 predicted frames at 30 Hz; boxes as centre/size / image size; no rotation.
data:
  source: jaad
  t_obs: 15
  t_fut: 45
  min_history: 15
  rotate: false
model:
  variant: bitrap_gmm
  components: 25
  input_dim: 4
  output_dim: 4
  hidden: 256
  mlp: [128, 64]
  future_hidden: 32
  decoder_input: 256
  dropout: 0.25
  # Floors in model units (image fractions, per second for velocities): log-sigma >= -4.5 keeps each
  # velocity sigma above ~0.7 px per frame and each goal sigma above ~21 px (x) / ~12 px (y); the
  # default -7 let the velocity sigmas fall to ~0.06 px per step on these interpolated annotations.
  log_sigma_min: -4.5
  # The official clamp (6) is reached ~100 px from the goal with 4-d boxes in image fractions, which
  # stops the goal head from learning; 30 is above what the floor above allows.
  goal_log_prob_max: 30.0
optim:
  lr: 1.0e-3
  lr_decay: 0.999
  batch_size: 128
  epochs: 12
  grad_clip: 1.0
  kl_floor: 0.07
run:
  seed: 0
  precision: fp32
  eval_samples: 20
  select_metric: ade       # best-of-20 mean L2 over the 4 box coordinates (pixels), on validation
