tasks:
- mw/drawer-close-v3
- mw/button-press-v3
- mw/push-v3
- mw/hammer-v3
- mw/sweep-into-v3
- mw/pick-place-v3
- mw/coffee-pull-v3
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
    episodes: 10
  - policy: scripted
    seed_offset: 1000
    episodes: 90
    noise: 1.0
    epsilon: 0.3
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
  prior-only:
    finetune:
      act: policy
    from_scratch: false
    evaluate:
      mode: policy
      baselines: false
  scratch:
    finetune:
      recipe: paper
    from_scratch: true
    evaluate:
      baselines: false
