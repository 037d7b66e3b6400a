# DeepMind Control Suite protocol (as in TD-MPC2 / DCWM): 1000 env steps, action repeat 2.
action_repeat: 2
max_env_steps: 1000
goal_observable: true       # unused on DMC
randomize_each_reset: true  # unused on DMC: initial states are always sampled from the reset seed
terminate_on_success: false # unused on DMC
