"""Motor control of the jaw: Soft Actor-Critic (sac), replay (buffer), the training loop (train), the brain (policy).

Knows the env interface (app.sim.env), not the database or the planner.
"""
