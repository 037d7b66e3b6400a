# The default: pretrain offline on logged data, then fine-tune online, planning inside a trust region around
# the prior policy that widens as online data arrives. Each value differs from the published one for a
# measured reason (README, "Recipes"; benchmarks/README.md).
agent:
  gamma: 0.95                 # horizon of the critic: offline Q at γ 0.99 over-estimates far from the data
  reward_input: next_code     # R(ĉ') instead of R(c, a): R(c, a) ranks perturbed expert actions against the truth offline
  bc_alpha: 2.5               # TD3+BC on the prior policy, offline and online
  mppi_mean_init: policy      # each plan starts from the prior policy's trajectory ...
  mppi_trust_radius: 0.05     # ... and every candidate stays within 0.05 of it (per action dimension) offline,
  trust_radius_end: 0.2       # widening to 0.2 over the first explore_episodes online episodes
  mppi_action: mean           # the score-weighted mean of the elites
  explore_start: 0.1          # start near the prior policy's competence, not at σ = 1
  explore_end: 0.05
  explore_episodes: 25
finetune:
  offline_ratio: 0.5
