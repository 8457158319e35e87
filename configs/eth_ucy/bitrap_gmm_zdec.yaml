# BiTraP-GMM closer to the official code than bitrap_gmm.yaml: the forward decoder also starts from
# [h, one-hot z] (official DEC_WITH_Z), so it runs once per component; at test each step's velocity
# is a fresh draw from its Gaussian (the official rsample), not the draw fed back to the backward
# GRU; and univ trains at least 3000 steps, as BiTraP-NP. Each of the three was screened on its own
# on univ validation (legacy); the combination itself was not screened before this file was written,
# and the test numbers of the single screens had been read by then: docs/results.md, "Closing the
# legacy GMM gap".
#   bitrap reproduce eth_ucy --model bitrap_gmm_zdec --protocol legacy --nll --nll-max-agents 6000 --set run.precision=bf16
# Everything else as bitrap_gmm.yaml. A training step costs ~1.8x bitrap_gmm's (docs/results.md).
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
  mi_weight: 1.0          # batch mutual information subtracted ...
  mi_on: posterior        # ... of the posterior (the official code takes the prior's: a tie on univ validation)
  forward_z: true         # forward decoder from [h, z], once per component (official)
  gmm_sample: fresh       # each step's velocity drawn afresh around its mean at test (official)
  hidden: 256
  mlp: [128, 64]
  future_hidden: 32
  decoder_input: 256
  dropout: 0.25
optim:
  lr: 1.0e-3
  lr_decay: 0.999         # per iteration
  batch_size: 128
  epochs: 12
  min_steps: 3000         # univ: 28 epochs of 109 steps (validation ADE 0.1925 -> 0.1865 for bitrap_gmm)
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
  precision: fp32        # the reproduce command above trains in bf16 autocast
  eval_samples: 20
  select_metric: ade
