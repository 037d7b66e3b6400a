tasks:
- mw/drawer-close-v3
- mw/button-press-v3
- mw/push-v3
- mw/hammer-v3
- mw/sweep-into-v3
- mw/pick-place-v3
- mw/coffee-pull-v3
- mw/assembly-v3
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
    episodes: 50
    seed_offset: 0
  - policy: scripted
    episodes: 50
    seed_offset: 1000
    noise: 0.3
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
  iql:
    finetune: {}
    from_scratch: false
    evaluate:
      baselines: false
    peer: iql
checkpoint: null
