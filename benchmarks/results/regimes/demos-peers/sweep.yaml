tasks:
- mw/push-v3
- mw/pick-place-v3
- mw/hammer-v3
- mw/coffee-pull-v3
seeds:
- 0
- 1
- 2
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
    episodes: 5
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
  rlpd:
    finetune: {}
    from_scratch: false
    evaluate:
      baselines: false
    peer: rlpd
checkpoint: null
