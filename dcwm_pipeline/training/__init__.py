"""Training loops (offline pretraining, online fine-tuning) and their metric log; the agent and its save format are
dcwm_pipeline.agent."""
