"""The rsl-rl 5.5 OnPolicyRunner configuration of a `PolicySpec` (thesis Table 3.1)."""

from __future__ import annotations

from typing import Any, Protocol

from ballbot_lab.core.spec import run_id
from ballbot_lab.rl.spec import PPOSpec

POLICY_ARTIFACT = "policy_torchscript"
"""The stored artifact name of a training's TorchScript policy, the file `train.load_policy` loads
(chapter 4's multi-policy stores one per member, `cluster_<c>/policy_torchscript`)."""
BEST_POLICY_ARTIFACT = "policy_best_torchscript"
"""The same for the best-validated policy (`load_policy(run_dir, "best")`), where a training validated."""


class TrainSpec(Protocol):
    """What PPO training reads of a run's spec: its seed and its `ppo` section (a `PPOSpec` or a
    subclass). `PolicySpec`, `Ch4PolicySpec` and `BalanceSpec` are ones."""

    @property
    def seed(self) -> int: ...

    @property
    def ppo(self) -> PPOSpec: ...


def rsl_rl_config(spec: TrainSpec) -> dict[str, Any]:
    """The full `train_cfg` of `rsl_rl.runners.OnPolicyRunner` for `spec`.

    rsl-rl 5.5 layout: separate `actor` and `critic` model dicts (the v3 `policy` key is gone),
    `obs_groups` naming the observation groups each reads, and the `algorithm` dict of PPO's
    constructor arguments. The runner writes into the dict it is given (`obs_groups`,
    `multi_gpu`): pass it a deep copy (`train.make_runner` does).

    Fixed choices, not in the spec: observation normalisation (running mean / std, exported with
    the policy), a Gaussian action distribution with a learnt state-independent std starting at
    `ppo.init_noise_std`, Adam, value loss coefficient 1 with clipping, gradient norm 1, advantages
    normalised over the whole batch. The learning rate follows `schedule(spec)`: rsl-rl's adaptive
    (KL-driven) one, or for "fixed" and "linear" rsl-rl keeps it and `train.train` sets it.
    """
    p = spec.ppo

    def model(**extra: Any) -> dict[str, Any]:
        return {
            "class_name": "rsl_rl.models:MLPModel",
            "hidden_dims": list(p.hidden),
            "activation": p.activation,
            "obs_normalization": True,
            **extra,
        }

    return {
        "num_steps_per_env": p.horizon,
        "save_interval": p.save_interval,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "actor": model(
            distribution_cfg={
                "class_name": "rsl_rl.modules:GaussianDistribution",
                "init_std": p.init_noise_std,
                "std_type": "scalar",
            }
        ),
        "critic": model(),
        "algorithm": {
            "class_name": "rsl_rl.algorithms:PPO",
            "num_learning_epochs": p.epochs,
            "num_mini_batches": p.num_mini_batches,
            "clip_param": p.clip,
            "gamma": p.gamma,
            "lam": p.lam,
            "value_loss_coef": 1.0,
            "entropy_coef": p.entropy_coef,
            "learning_rate": p.learning_rate,
            "max_grad_norm": 1.0,
            "optimizer": "adam",
            "use_clipped_value_loss": True,
            "schedule": "adaptive" if schedule(spec) == "adaptive" else "fixed",
            "desired_kl": p.kl_target,
            "normalize_advantage_per_mini_batch": False,
            "rnd_cfg": None,
            "symmetry_cfg": None,
        },
        "logger": "tensorboard",
        "check_for_nan": True,
        "torch_compile_mode": None,
        "run_name": run_id(spec),
    }


def schedule(spec: TrainSpec) -> str:
    """The learning-rate schedule of `spec` (`PPOSpec.schedule`)."""
    return spec.ppo.schedule


def learning_rate_at(spec: TrainSpec, iteration: int) -> float:
    """The rate of 0-based PPO iteration `iteration` under a "fixed" or "linear" schedule (linear:
    `learning_rate` * (1 - iteration / iterations))."""
    p = spec.ppo
    if schedule(spec) == "linear":
        return p.learning_rate * (1.0 - min(iteration, p.iterations - 1) / p.iterations)
    return p.learning_rate
