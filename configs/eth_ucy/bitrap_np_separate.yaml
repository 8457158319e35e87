# BiTraP-NP with the paper's best-of-many (goal and path minima taken separately, Yao et al.,
# RA-L 2021, Eq. 3) instead of the official code's goal-selected path; otherwise as bitrap_np.yaml.
#   bitrap train configs/eth_ucy/bitrap_np_separate.yaml --set data.scene=hotel --out runs/np_sep_hotel
#   bitrap train configs/eth_ucy/bitrap_np_separate.yaml --set data.scene=hotel --set data.protocol=legacy --out runs/np_sep_hotel_legacy
#   bitrap reproduce eth_ucy --model bitrap_np_separate --protocol honest
# Only what differs from the dataclass defaults (bitrap/config.py) would need to be here; the
# settings that define the paper's model are repeated for the reader.
data:
  source: eth_ucy
  scene: eth
  protocol: honest        # honest | legacy (the Trajectron++ leak, for reproducing published numbers only)
  min_history: 2          # training windows with >= 2 observed steps; val/test need all 8
  rotate: true            # one of 24 rotations per training window
model:
  variant: bitrap_np
  hidden: 256
  latent: 32
  mlp: [128, 64]
  future_hidden: 32
  decoder_input: 256
  dropout: 0.25
  k_train: 20
  best_of_many: separate  # min goal error and min path error, each over the K samples
  select_precision: bf16  # the no-gradient pass that finds the best path; loss and gradients in fp32
optim:
  lr: 1.0e-3
  lr_decay: 0.999         # per iteration
  batch_size: 128
  # The official 50 epochs are not needed: with lr decaying 0.999 per step the rate is 3e-5
  # after ~3500 steps (12 epochs of ~290 steps) and validation ADE has stopped moving by then
  # (metrics.jsonl of the reproduce runs; docs/results.md). univ's training split is smaller
  # (109 steps per epoch), so min_steps gives it 28 epochs; the other scenes have >= 259 per epoch.
  epochs: 12
  min_steps: 3000
  grad_clip: 1.0
  kl_max: 100.0
  kl_center: 400
  kl_width: 100.0
  kl_floor: 0.001
run:
  seed: 0
  precision: fp32        # bf16 autocast is ~10% faster here with the same validation ADE (docs/results.md)
  eval_samples: 20
  select_metric: ade
