# BiTraP-GMM on ETH-UCY, leave-one-scene-out (Yao et al., RA-L 2021, Tables II-III).
#   bitrap train configs/eth_ucy/bitrap_gmm.yaml --set data.scene=hotel --out runs/gmm_hotel
#   bitrap train configs/eth_ucy/bitrap_gmm.yaml --set data.scene=hotel --set data.protocol=legacy --out runs/gmm_hotel_legacy
#   bitrap reproduce eth_ucy --model bitrap_gmm --protocol honest --nll
# Only what differs from the dataclass defaults (bitrap/config.py) would need to be here; the
# settings that define the paper's model are repeated for the reader.
data:
  source: eth_ucy
  scene: eth
  protocol: honest        # honest | legacy (the Trajectron++ leak, for reproducing published numbers only)
  min_history: 2          # training windows with >= 2 observed steps; val/test need all 8
  rotate: true            # one of 24 rotations per training window
model:
  variant: bitrap_gmm
  components: 25          # categorical latent (official: 25)
  bi_loss: true           # backward NLL from the true goal
  mi_weight: 1.0          # batch mutual information of the posterior subtracted (official: the prior's;
                          # a tie on univ validation, docs/results.md "Closing the legacy GMM gap")
  hidden: 256
  mlp: [128, 64]
  future_hidden: 32
  decoder_input: 256
  dropout: 0.25
optim:
  lr: 1.0e-3
  lr_decay: 0.999         # per iteration
  batch_size: 128
  # The official 50 epochs are not needed: with lr decaying 0.999 per step the rate is 3e-5
  # after ~3500 steps (12 epochs of ~290 steps) and validation ADE has stopped moving by then
  # (metrics.jsonl of the reproduce runs; docs/results.md). No optim.min_steps here: the GMM
  # tables were trained before it existed (univ: 12 epochs of 109 steps; see docs/results.md).
  epochs: 12
  grad_clip: 1.0
  kl_max: 100.0
  kl_center: 400
  kl_width: 100.0
  kl_floor: 0.07          # official GMM setting
  zclip_start: 0.05       # |logit| bound ramped 0.05 -> 5 around iteration 300
  zclip_max: 5.0
  zclip_center: 300
  zclip_width: 60.0
run:
  seed: 0
  precision: fp32        # bf16 autocast is ~10% faster here with the same validation ADE (docs/results.md)
  eval_samples: 20
  select_metric: ade
