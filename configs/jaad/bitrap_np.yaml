# BiTraP-NP on JAAD boxes (Yao et al., RA-L 2021, Table I), default split.
#   bitrap train configs/jaad/bitrap_np.yaml --out runs/jaad_np
#   bitrap eval runs/jaad_np --split test --samples 20
# 15 observed + 45 predicted frames at 30 Hz; boxes as centre/size / image size; no rotation.
data:
  source: jaad
  t_obs: 15
  t_fut: 45
  min_history: 15
  rotate: false
model:
  variant: bitrap_np
  input_dim: 4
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
  lr_schedule: plateau     # the official JAAD NP config: ReduceLROnPlateau (x0.2 after >5 epochs without
  plateau_factor: 0.2      # improvement, floor 1e-7) and 50 epochs; it steps on the validation loss
  plateau_patience: 5      # (optim.plateau_on=val_loss), we on the validation best-of-20 ADE that picks `best`
  plateau_min_lr: 1.0e-7
  batch_size: 128
  epochs: 50
  grad_clip: 1.0
run:
  seed: 0
  precision: fp32
  eval_samples: 20
  select_metric: ade       # best-of-20 mean L2 over the 4 box coordinates (pixels), on validation
