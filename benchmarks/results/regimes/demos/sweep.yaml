tasks:
- mw/push-v3
- mw/pick-place-v3
seeds:
- 0
stages:
- collect
- pretrain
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
  eval_every: 1500
  eval_episodes: 10
  checkpoint_every: 1500
evaluate:
  episodes: 20
arms:
  default:
    finetune: {}
    from_scratch: false
    evaluate: {}
  offline:
    finetune: false
    from_scratch: false
    evaluate: {}
