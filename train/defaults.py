"""Per-env tuned training defaults, in one place.

Each entry overrides the algorithm config's generic defaults for that env.
The numbers were tuned on 2 CPU cores (see BENCHMARKS.md for the runs).
"""

PPO = {
  # 15 s episodes of level-(3) starts; the eval reward plateaus after ~0.3 M
  # steps (longer runs, gamma 0.99, lr 3e-4 or 128x128 nets: same 87-90 %).
  "cartpole_balance": dict(num_timesteps=600_000),
  # Stops at the first periodic evaluation with every one of its 200 Table 1 starts swung up and
  # held (1.23 M steps at seed 0; 3 M caps it). Periodic success 99-99.5 % came with 97.5-100 % on
  # the final evaluation's other starts, 100 % always with 100 % (docs/cartpole_swingup_and_balance.md).
  "cartpole_swingup": dict(num_timesteps=3_000_000, num_eval_envs=200, stop_success_rate=1.0),
  # Domain randomisation, latency, noise, pushes (mjx_envs/registry.py): γ 0.99 with an entropy
  # cost of 0.01 (γ 0.99 alone: 0 % at 6 M steps; γ 0.97: latency 2 at 84-94 %); its periodic
  # evaluation (128 randomised plants) first reaches 100 % at 4.5 M steps at seed 0, where the stop
  # rule ends it (docs/robust_policies.md).
  "cartpole_swingup_robust": dict(num_timesteps=6_000_000, discounting=0.99, entropy_cost=1e-2, stop_success_rate=1.0),
  # lr 1e-3 collapsed mid-run (eval reward 1070 -> 33); 3e-4 with gamma 0.99 is stable.
  # Training episodes as long as the 30 s test: with the env's 15 s episodes a slow cart
  # drift is never penalised and 1 % of the 30 s tests ran into the rail (99.0-99.5 %);
  # with 30 s episodes and a gradient-norm clip of 1 every checkpoint from 2 M steps on
  # held 200/200 (measured 2.0, 2.9, 4.6, 5.2 M steps; notes in BENCHMARKS.md).
  "double_cartpole_balance": dict(
    num_timesteps=3_000_000, learning_rate=3e-4, discounting=0.99, episode_seconds=30.0, max_grad_norm=1.0
  ),
  "double_cartpole_swingup": dict(num_timesteps=20_000_000),
  # The CPU-sized peer config of the training issue (512 envs, 64x64,
  # 16 minibatches x 8 updates, gamma 0.995), reward scaling 10 as in
  # Playground's recipe. Measured: 825 after 11.8 M steps, still rising;
  # reward-scaling 1 or 256 envs stayed near 240 at 6 M steps.
  "cartpole_swingup_dmc": dict(
    num_timesteps=16_000_000,
    discounting=0.995,
    unroll_length=30,
    num_envs=512,
    batch_size=512,
    num_minibatches=16,
    num_updates_per_batch=8,
    entropy_cost=1e-2,
    reward_scaling=10.0,
  ),
}

SAC = {
  "cartpole_balance": dict(num_timesteps=100_000),
  "cartpole_swingup": dict(num_timesteps=300_000),
  "double_cartpole_balance": dict(num_timesteps=300_000),
  "double_cartpole_swingup": dict(num_timesteps=1_000_000),
  # Each action held 4 control steps (40 ms decisions; gamma 0.99 per decision is
  # 0.9975 per 10 ms step), 64x64 networks, replay starts after 2048 decisions (8192
  # env steps): every seed's periodic evaluation passes 820 within the budget, where
  # 128x128 networks deciding every step mostly did not, at 2.4x the compute per env
  # step (figures in BENCHMARKS.md). It swings up
  # against the +-1.8 m rail (DMC's walls are a joint limit its reward ignores).
  "cartpole_swingup_dmc": dict(
    num_timesteps=800_000, hidden=(64, 64), discounting=0.99, action_repeat=4, min_replay_size=2048, num_evals=17
  ),
}

# ---- the report's other algorithms (figures in ALGORITHMS.md) ----
# Generic defaults live in each config; these are the per-task budgets.
DQN = {
  "cartpole_balance": dict(num_timesteps=200_000),
  "cartpole_swingup": dict(num_timesteps=300_000),
  "double_cartpole_balance": dict(num_timesteps=300_000),
  "double_cartpole_swingup": dict(num_timesteps=500_000),
}

DDPG = {
  "cartpole_balance": dict(num_timesteps=100_000),
  "cartpole_swingup": dict(num_timesteps=300_000),
  "double_cartpole_balance": dict(num_timesteps=300_000),
  "double_cartpole_swingup": dict(num_timesteps=500_000),
}

A2C = {
  "cartpole_balance": dict(num_timesteps=1_000_000),
  "cartpole_swingup": dict(num_timesteps=3_000_000),
  "double_cartpole_balance": dict(num_timesteps=3_000_000, learning_rate=3e-4, discounting=0.99),
  "double_cartpole_swingup": dict(num_timesteps=5_000_000),
}

# Throw-catch (train.throw_catch): the catcher's curriculum is Table 3
# levels (1) -> (3) for the single pole; the double pole has one Table 3
# row, so its curriculum is that row, then the §2.4.3 catcher starts. The
# hand-over region lies inside the last level's starts.
THROW_CATCH = {
  "cartpole_swingup": dict(
    catcher_curriculum="balance_1,balance_2,balance_3",
    catcher_steps_per_level=300_000,
    num_timesteps=2_000_000,
    handover_theta_rad=0.3,
    handover_omega_rad_s=1.8,
    hold_init="thrower",
  ),
  "double_cartpole_swingup": dict(
    catcher_curriculum="balance,catcher",
    catcher_steps_per_level=1_000_000,
    num_timesteps=10_000_000,
    handover_theta_rad=0.2,
    handover_omega_rad_s=1.5,
    discounting=0.99,
    learning_rate=3e-4,
    hold_init="swingup_noise",
  ),
}
