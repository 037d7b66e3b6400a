# The default: pretrain offline on logged data, then fine-tune online, planning inside a narrow trust region
# around the prior policy. Each value differs from the published one for a measured reason (README, "Recipes";
# benchmarks/README.md).
agent:
  gamma: 0.95                 # horizon of the critic: offline Q at γ 0.99 over-estimates far from the data
  reward_input: next_code     # R(ĉ') instead of R(c, a): R(c, a) ranks perturbed expert actions against the truth offline
  prior_input: obs            # the prior policy reads the observation: from the codes it reached 0–10 % on push and
                              # pick-place where behaviour cloning on the observation reaches 100 %
  bc_alpha: 0.1               # TD3+BC, close to behaviour cloning: at α 2.5 the offline critic pulled the policy to 0–10 %
  bc_return_temperature: 0.2  # copy the best logged episodes, not the average: on logs that are 90 % a very noisy
                              # expert's, uniform weights left push's prior policy at 0–5 % (README, "weak data")
  mppi_mean_init: policy      # each plan starts from the prior policy's trajectory ...
  mppi_trust_radius: 0.05     # ... and every candidate stays within 0.05 of it (per action dimension); widening it
                              # online (trust_radius_end: 0.2) lost the prior policy's competence within 2,000 steps
  mppi_action: mean           # the score-weighted mean of the elites
  explore_start: 0.05         # stay near the prior policy's competence: σ 0.3 (and 0.1 with a widening radius)
  explore_end: 0.05           # threw it away in the first online episodes
  explore_episodes: 25
pretrain:
  prior_epochs: 150           # then 5,273 policy-only updates on 100 episodes (90 train): the policy needs far more than the model
  prior_min_steps: 5000       # and as many on small data: 2,100 on the quickstart's 40 reach episodes left its prior at 45 %
finetune: {}                  # FinetuneConfig's schedule: at least half of each batch offline (offline_ratio 0.5)
