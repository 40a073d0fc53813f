"""PPO training of the chapter 3 arm policies on rsl-rl (docs/training.md).

`vecenv.FallVecEnv` adapts the batched `FallTask` to rsl-rl's `VecEnv`, `config.rsl_rl_config` builds
the OnPolicyRunner configuration from a `PolicySpec`, and `train.train` / `train.load_policy` run a
training (resumable, with TensorBoard logs, checkpoints and TorchScript / ONNX exports) and load its
deterministic policy for evaluation.
"""
