"""ballbot-lab: reproduce and extend the experiments of a PhD thesis on RL for humanoid ballbots.

`import ballbot_lab` registers the package's gymnasium environments, so

    import gymnasium
    import ballbot_lab  # noqa: F401
    env = gymnasium.make("BallbotFall-v0", arms="left_bent")   # or "BallbotBalance-v0"

They are registered by entry-point string: the env modules (and MuJoCo, torch) are imported only
when `gymnasium.make` builds one.
"""

__version__ = "0.2.0"

GYM_ENVS = (
    ("BallbotFall-v0", "ballbot_lab.falls.gym_env:BallbotFallEnv"),
    ("BallbotBalance-v0", "ballbot_lab.balance.gym_env:BallbotBalanceEnv"),
)
"""(id, entry point) of each gymnasium environment: chapter 3's fall, chapter 5's balance."""


def register_envs() -> None:
    """Register `GYM_ENVS` with gymnasium; ids already registered are left as they are."""
    import gymnasium

    for env_id, entry_point in GYM_ENVS:
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point)


register_envs()
