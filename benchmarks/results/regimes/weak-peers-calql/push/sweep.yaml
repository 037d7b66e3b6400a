tasks:
- mw/push-v3
seeds:
- 0
stages:
- collect
- finetune
- evaluate
recipe: null
preset: null
retries: 2
collect:
  seed_stride: 100000
  sources:
  - policy: scripted
    seed_offset: 0
    episodes: 10
  - policy: scripted
    seed_offset: 1000
    episodes: 90
    noise: 1.0
    epsilon: 0.3
pretrain: {}
finetune:
  steps: 3000
  eval_every: 3000
  eval_episodes: 20
  checkpoint_every: 1500
  eval_at_start: false
evaluate:
  episodes: 20
arms:
  calql:
    finetune: {}
    from_scratch: false
    evaluate:
      baselines: false
    peer: calql
checkpoint: null
