# BiTraP-NP on JAAD with box velocities as extra inputs (8-d: box + backward difference, as the
# BiTraP-GMM JAAD config); the model as configs/jaad/bitrap_np.yaml, but the schedule its rows in
# docs/results.md were trained with: exponential decay per step, 12 epochs (their commands add
# optim.min_steps=3000 or optim.epochs=50), not that config's plateau schedule.
#   bitrap train configs/jaad/bitrap_np_velocity.yaml --out runs/jaad_np_velocity
#   bitrap eval runs/jaad_np_velocity --split test --samples 20
# 15 observed + 45 predicted frames at 30 Hz; boxes as centre/size / image size; no rotation.
data:
  source: jaad
  t_obs: 15
  t_fut: 45
  min_history: 15
  rotate: false
  box_features: box_velocity   # observed boxes plus their backward differences (observed only)
model:
  variant: bitrap_np
  input_dim: 8
  output_dim: 4
  hidden: 256
  latent: 32
  mlp: [128, 64]
  future_hidden: 32
  decoder_input: 256
  dropout: 0.25
  k_train: 20
optim:
  lr: 1.0e-3
  lr_decay: 0.999
  batch_size: 128
  epochs: 12
  grad_clip: 1.0
run:
  seed: 0
  precision: fp32
  eval_samples: 20
  select_metric: ade       # best-of-20 mean L2 over the 4 box coordinates (pixels), on validation
