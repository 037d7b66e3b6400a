# Weak data: what a user's own mixed-quality logs look like. Per task and seed, 10 scripted-expert episodes and
# 90 very noisy ones (Gaussian σ 1.0, then a uniform random action with probability 0.3: with it the expert itself
# succeeds in 0 % of 30 episodes on push and on pick-place). Everything else is the defaults.
#   dcwm sweep --file configs/sweep/weak.yaml --out runs/sweep/weak
#   dcwm sweep --file configs/sweep/weak.yaml --arms ablation --out runs/sweep/weak     # + the arms that say what planning adds
tasks: [mw/drawer-close-v3, mw/button-press-v3, mw/push-v3, mw/hammer-v3, mw/sweep-into-v3, mw/pick-place-v3,
        mw/coffee-pull-v3, mw/assembly-v3]
seeds: [0]
stages: [collect, pretrain, finetune, evaluate]
collect:
  seed_stride: 100000          # sweep seed s collects from seeds s·100000 + seed_offset on
  policy: scripted
  sources:
    - {seed_offset: 0, episodes: 10}
    - {seed_offset: 1000, episodes: 90, noise: 1.0, epsilon: 0.3}
pretrain: {}
finetune:
  steps: 3000
  eval_every: 1500
  eval_episodes: 10
  checkpoint_every: 1500
evaluate:
  episodes: 20
