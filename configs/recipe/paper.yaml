# The published DC-MPC algorithm and schedule (Scannell et al., ICLR 2025; aidanscannell/dcmpc), kept for
# reproduction. AgentConfig's defaults *are* the published values, so this recipe changes none of them;
# with `--preset paper` it is the reference agent at its published size:
#   dcwm finetune --from-scratch --recipe paper --preset paper --task mw/<task>
agent: {}
finetune:
  seed_episodes: 10        # random episodes, then one update per seed step in a burst, before planning starts
