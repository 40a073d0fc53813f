"""The chapter 3 reward variants as named terms (thesis eqs. 3.1-3.10, weights of Tables 3.2-3.4).

Inputs are the episode statistics of `sim.damage.DamageAccumulator`; every term is multiplied by
the spec's one `scale`. The total reward of a step is the sum of its terms, always.

| variant  | every control step            | when the episode ends                        |
|----------|-------------------------------|----------------------------------------------|
| baseline | r_m = w_v ||qdot||            | r_eb = w_b max_t S_c, r_ej = w_j max_t S_y     |
| momentum | r_m                           | r_eb, r_ej, r_em = w_m max_t S_m               |
| mean     | r_m                           | r_eb = w_b mean(top-5 S_c), r_ej = w_j mean(top-5 S_y) |
| dense    | r_eb = w_b max_{tau<=t} S_c, r_ej = w_j max_{tau<=t} S_y | nothing more           |
"""

from __future__ import annotations

from typing import Any

from ballbot_lab.core.arrays import namespace
from ballbot_lab.falls.spec import RewardSpec

TERMS = ("r_m", "r_eb", "r_ej", "r_em")


def reward_terms(
    spec: RewardSpec,
    *,
    joint_speed: Any,
    done: Any,
    max_sc: Any,
    max_sy: Any,
    max_sm: Any,
    top_sc: Any,
    top_sy: Any,
) -> dict[str, Any]:
    """Each term for a batch of robots at one control step.

    joint_speed: ||qdot|| of the 14 arm joints at the end of the step; done: whether the episode
    ends with this step; max_*: the episode's running maxima of S_c, S_y, S_m so far (this step
    included); top_*: its five largest S_c and S_y so far. Arrays of numpy or torch (one namespace).
    """
    xp = namespace(joint_speed, max_sc)
    terms = {name: xp.zeros_like(max_sc) for name in TERMS}
    v = spec.variant
    if v == "dense":
        terms["r_eb"] = spec.w_b * max_sc
        terms["r_ej"] = spec.w_j * max_sy
    else:
        terms["r_m"] = spec.w_v * joint_speed
        end = xp.astype(xp.asarray(done), xp.bool)
        if v == "mean":
            terms["r_eb"] = xp.where(end, spec.w_b * xp.mean(top_sc, axis=1), 0.0)
            terms["r_ej"] = xp.where(end, spec.w_j * xp.mean(top_sy, axis=1), 0.0)
        else:
            terms["r_eb"] = xp.where(end, spec.w_b * max_sc, 0.0)
            terms["r_ej"] = xp.where(end, spec.w_j * max_sy, 0.0)
        if v == "momentum":
            terms["r_em"] = xp.where(end, spec.w_m * max_sm, 0.0)
    return {name: spec.scale * value for name, value in terms.items()}


def total(terms: dict[str, Any]) -> Any:
    """The reward: the sum of its terms."""
    xp = namespace(*terms.values())
    return xp.sum(xp.stack([terms[name] for name in TERMS]), axis=0)
