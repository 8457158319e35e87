# bitrap_np_bwd32 (BiTraP-NP at the paper's width except for a 32-wide backward decoder GRU and
# input) distilled from a trained paper-width bitrap_np run of the same scene, protocol and seed
# (bitrap/distill.py). The student starts from the teacher's encoder, latent nets, goal head and
# forward decoder and trains only its decoder, on the usual loss plus the distance between its
# paths and the teacher's for the same prior draws. Train the teachers first:
#   bitrap reproduce eth_ucy --model bitrap_np --protocol honest
#   bitrap reproduce eth_ucy --model bitrap_np_bwd32_distill --protocol honest
# Latency is bitrap_np_bwd32's (docs/benchmarks.md); accuracy in docs/results.md.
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
  backward_hidden: 32
  backward_input: 32
  dropout: 0.25
  k_train: 20
  best_of_many: goal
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
distill:
  # the teacher's run directory; {scene}, {seed} and {protocol} come from this run's config
  teacher: runs/reproduce/eth_ucy/bitrap_np-{protocol}/seed{seed}/{scene}
  weight: 1.0             # path-matching term, summed over steps like the path loss
  samples: 4              # prior draws per agent and step (the teacher's 256-wide rollout is the cost)
  freeze: true            # only the decoder trains; the goals stay the teacher's
