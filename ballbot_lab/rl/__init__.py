"""The rsl-rl glue every chapter trains through (docs/training.md).

`spec.PPOSpec` is the PPO section of every trained kind, `config.rsl_rl_config` builds the
OnPolicyRunner configuration from it, `task_vecenv.TaskVecEnv` adapts a batched task to rsl-rl's
`VecEnv` (chapter 3's `falls.vecenv`, chapter 5's `balance.vecenv`), `gym_base` is the single-robot
gymnasium skeleton, and `train.train` / `train.load_policy` run a training (resumable, with
TensorBoard logs, checkpoints and TorchScript / ONNX exports) and load its deterministic policy.
"""
