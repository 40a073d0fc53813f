"""The rsl-rl 5.5 OnPolicyRunner configuration of a `PolicySpec` (thesis Table 3.1)."""

from __future__ import annotations

from typing import Any

from ballbot_lab.spec import PolicySpec, run_id


def rsl_rl_config(spec: PolicySpec) -> dict[str, Any]:
    """The full `train_cfg` of `rsl_rl.runners.OnPolicyRunner` for `spec`.

    rsl-rl 5.5 layout: separate `actor` and `critic` model dicts (the v3 `policy` key is gone),
    `obs_groups` naming the observation groups each reads, and the `algorithm` dict of PPO's
    constructor arguments. The runner writes into the dict it is given (`obs_groups`,
    `multi_gpu`): pass it a deep copy (`train.make_runner` does).

    Fixed choices, not in the spec: observation normalisation (running mean / std, exported with
    the policy), a Gaussian action distribution with a learnt state-independent std starting at
    `ppo.init_noise_std`, Adam, value loss coefficient 1 with clipping, gradient norm 1, advantages
    normalised over the whole batch. The adaptive (KL-driven) learning-rate schedule, unless the
    spec's ppo section has a `schedule` field (chapter 5's `BalancePPOSpec`) that says "fixed".
    """
    p = spec.ppo

    def model(**extra: Any) -> dict[str, Any]:
        return {"class_name": "rsl_rl.models:MLPModel", "hidden_dims": list(p.hidden), "activation": p.activation,
                "obs_normalization": True, **extra}

    return {
        "num_steps_per_env": p.horizon,
        "save_interval": p.save_interval,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "actor": model(distribution_cfg={"class_name": "rsl_rl.modules:GaussianDistribution",
                                         "init_std": p.init_noise_std, "std_type": "scalar"}),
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
            "schedule": getattr(p, "schedule", "adaptive"),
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
