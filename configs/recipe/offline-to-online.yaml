# The default: pretrain offline on logged data, then fine-tune online, planning inside a narrow trust region
# around the prior policy. Each value differs from the published one for a measured reason (README, "Recipes";
# benchmarks/README.md).
agent:
  gamma: 0.95                 # horizon of the critic: offline Q at γ 0.99 over-estimates far from the data
  reward_input: next_code     # R(ĉ') instead of R(c, a): R(c, a) ranks perturbed expert actions against the truth offline
  bc_alpha: 2.5               # TD3+BC on the prior policy, offline and online
  mppi_mean_init: policy      # each plan starts from the prior policy's trajectory ...
  mppi_trust_radius: 0.05     # ... and every candidate stays within 0.05 of it (per action dimension); widening it
                              # online (trust_radius_end: 0.2) lost the prior policy's competence within 2,000 steps
  mppi_action: mean           # the score-weighted mean of the elites
  explore_start: 0.05         # stay near the prior policy's competence: σ 0.3 (and 0.1 with a widening radius)
  explore_end: 0.05           # threw it away in the first online episodes
  explore_episodes: 25
finetune:
  offline_ratio: 0.5
