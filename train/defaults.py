"""Per-env tuned training defaults, in one place.

Each entry overrides the algorithm config's generic defaults for that env.
The numbers were tuned on 2 CPU cores (see BENCHMARKS.md for the runs).
"""

PPO = {
    "cartpole_balance": dict(num_timesteps=1_000_000),
    "cartpole_swingup": dict(num_timesteps=3_000_000),
    "double_cartpole_balance": dict(num_timesteps=5_000_000),
    "double_cartpole_swingup": dict(num_timesteps=20_000_000),
    "cartpole_swingup_dmc": dict(num_timesteps=10_000_000, discounting=0.995, unroll_length=30),
}

SAC = {
    "cartpole_balance": dict(num_timesteps=100_000),
    "cartpole_swingup": dict(num_timesteps=300_000),
    "double_cartpole_balance": dict(num_timesteps=300_000),
    "double_cartpole_swingup": dict(num_timesteps=1_000_000),
    "cartpole_swingup_dmc": dict(num_timesteps=300_000),
}
