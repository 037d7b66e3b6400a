# MetaWorld v3 protocol used by DCWM and TD-MPC2, so numbers compare with the published curves.
action_repeat: 2          # env steps per agent step
max_env_steps: 200        # 200 env steps = 100 agent steps per episode
goal_observable: true     # the goal position is part of the 39-d observation
randomize_each_reset: true  # object and goal positions re-sampled at every reset (seeded)
terminate_on_success: false # fixed-length episodes; success is reported, not a terminal
